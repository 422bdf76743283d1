"""Runs people can find: a name, a sample id and notes on every job, set at submission, changed by
operators (each change an event naming who), searched and filtered in the job list; and every
date the API gives carries its time zone. (With SCRAPELAB_TEST_POSTGRES, on PostgreSQL.)"""

from __future__ import annotations

import re
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest

from tests.server.conftest import SMALL_SCRAPE, Api, auth, kill_leftover_workers, make_settings, running_service

ISO_WITH_ZONE = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(\.\d+)?(Z|[+-]\d\d:\d\d)$")
ISO_ANY = re.compile(r"^\d{4}-\d\d-\d\d[T ]\d\d:\d\d")


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    settings = make_settings(tmp_path_factory.mktemp("metadata") / "data")
    try:
        with running_service(settings) as found:
            yield found
    finally:
        kill_leftover_workers(settings)


def done_with(api: Api, *found: dict[str, Any]) -> None:
    """Abort jobs a test no longer needs: the module's service has two slots."""
    for job in found:
        api.post(job["id"], "abort")


def submit(api: Api, kind: str = "scrape", params: dict[str, Any] | None = None, **details: Any) -> Any:
    body = {"kind": kind, "params": SMALL_SCRAPE if params is None else params, **details}
    return api.client.post("/api/jobs", json=body, headers=auth("operator"))


def jobs(api: Api, **query: Any) -> Any:
    return api.client.get("/api/jobs", params=query)


def ids(response: Any) -> set[str]:
    assert response.status_code == 200, response.text
    return {item["id"] for item in response.json()["items"]}


def test_a_job_keeps_its_name_sample_and_notes_in_its_record_and_the_list(api: Api) -> None:
    response = submit(api, name="  Vial 12, 2nd try ", sample="V-12", notes="crystals stuck at the bottom\nretry")
    assert response.status_code == 201, response.text
    job = response.json()
    assert (job["name"], job["sample"], job["notes"]) == (
        "Vial 12, 2nd try",
        "V-12",
        "crystals stuck at the bottom\nretry",
    )
    assert api.job(job["id"])["name"] == "Vial 12, 2nd try"
    listed = next(item for item in jobs(api).json()["items"] if item["id"] == job["id"])
    assert (listed["name"], listed["sample"]) == ("Vial 12, 2nd try", "V-12")
    unnamed = submit(api, kind="evaluate", params={"episodes": 1}).json()
    assert (unnamed["name"], unnamed["sample"], unnamed["notes"]) == (None, None, None)
    done_with(api, job, unnamed)


@pytest.mark.parametrize(
    ("details", "field", "says"),
    [
        ({"name": "x" * 121}, "name", "at most 120 characters"),
        ({"sample": "s" * 65}, "sample", "at most 64 characters"),
        ({"notes": "n" * 4001}, "notes", "at most 4000 characters"),
        ({"name": "two\nlines"}, "name", "one line"),
        ({"name": "two\u2028lines"}, "name", "one line"),  # LINE SEPARATOR
        ({"name": "two\u2029paragraphs"}, "name", "one line"),  # PARAGRAPH SEPARATOR
        ({"name": "next\x85line"}, "name", "U+0085"),  # NEXT LINE, a C1 control
        ({"name": "form\x0cfeed"}, "name", "one line"),
        ({"sample": "V\u2028-12"}, "sample", "one line"),
        ({"sample": "V\x85-12"}, "sample", "one line"),
        ({"sample": "V\x9b-12"}, "sample", "control characters"),  # a C1 control (CSI)
        ({"sample": 12}, "sample", "valid string"),
    ],
)
def test_details_too_long_or_malformed_are_refused_at_their_field(
    api: Api, details: dict[str, Any], field: str, says: str
) -> None:
    response = submit(api, **details)
    assert response.status_code == 422, response.text
    problems = response.json()["detail"]
    assert any(p["loc"][-1] == field and says in p["msg"] for p in problems), problems


@pytest.mark.parametrize(("field", "value"), [("name", "vial 12\u2028retry"), ("sample", "V-12\x85")])
def test_a_line_or_paragraph_separator_cannot_be_patched_into_a_one_line_field(
    api: Api, field: str, value: str
) -> None:
    job = submit(api, name="one line", sample="V-1").json()
    response = api.client.patch(f"/api/jobs/{job['id']}", json={field: f"{value} again"}, headers=auth("operator"))
    assert response.status_code == 422, response.text
    assert any(p["loc"][-1] == field and "must be one line" in p["msg"] for p in response.json()["detail"])
    assert (api.job(job["id"])["name"], api.job(job["id"])["sample"]) == ("one line", "V-1")
    done_with(api, job)


def test_operators_change_the_details_and_each_change_is_an_event_naming_who(api: Api) -> None:
    job = submit(api, name="first", sample="V-1").json()
    changed = api.client.patch(
        f"/api/jobs/{job['id']}", json={"name": "renamed", "notes": "seen by Olive"}, headers=auth("operator")
    )
    assert changed.status_code == 200, changed.text
    assert (changed.json()["name"], changed.json()["sample"], changed.json()["notes"]) == (
        "renamed",
        "V-1",
        "seen by Olive",
    )
    cleared = api.client.patch(f"/api/jobs/{job['id']}", json={"sample": None}, headers=auth("admin"))
    assert cleared.status_code == 200 and cleared.json()["sample"] is None
    unchanged = api.client.patch(f"/api/jobs/{job['id']}", json={"name": "renamed"}, headers=auth("admin"))
    assert unchanged.status_code == 200
    edits = [e for e in api.events(job["id"]) if e["kind"] == "details_changed"]
    assert [e["by"] for e in edits] == ["olive", "ada"]  # the unchanged one made no event
    assert edits[0]["data"]["changes"] == {
        "name": {"from": "first", "to": "renamed"},
        "notes": {"from": None, "to": "seen by Olive"},
    }
    assert "olive changed name 'first' → 'renamed'" in edits[0]["message"]
    assert api.job(job["id"])["name"] == "renamed"
    done_with(api, job)


def test_only_operators_change_details_and_bad_changes_say_what_to_fix(api: Api) -> None:
    job = submit(api, name="kept").json()
    url = f"/api/jobs/{job['id']}"
    viewer = api.client.patch(url, json={"name": "no"}, headers=auth("viewer"))
    assert viewer.status_code == 403 and "operator" in viewer.json()["detail"]
    assert api.client.patch(url, json={"name": "no"}).status_code == 401
    empty = api.client.patch(url, json={}, headers=auth("operator"))
    assert empty.status_code == 422 and "at least one of name, sample, notes" in empty.text
    unknown = api.client.patch(url, json={"params": {}}, headers=auth("operator"))
    assert unknown.status_code == 422 and unknown.json()["detail"][0]["loc"] == ["body", "params"]
    long = api.client.patch(url, json={"notes": "n" * 5000}, headers=auth("operator"))
    assert long.status_code == 422 and long.json()["detail"][0]["loc"] == ["body", "notes"]
    missing = api.client.patch("/api/jobs/nosuchjob", json={"name": "x"}, headers=auth("operator"))
    assert missing.status_code == 404
    assert api.job(job["id"])["name"] == "kept"
    done_with(api, job)


def test_the_list_is_searched_and_filtered(api: Api) -> None:
    before = datetime.now(UTC) - timedelta(seconds=1)
    alpha = submit(api, name="Alpha run 100%_sure", sample="VIAL-A7", notes="fine powder").json()
    beta = submit(api, name="beta", sample="vial-b9", notes="Crystals clumped").json()
    evaluation = submit(api, kind="evaluate", params={"episodes": 1}, name="alpha evaluation").json()
    after = datetime.now(UTC) + timedelta(seconds=1)
    mine = {alpha["id"], beta["id"], evaluation["id"]}

    assert ids(jobs(api, q="ALPHA")) & mine == {alpha["id"], evaluation["id"]}  # any case, in the name
    assert ids(jobs(api, q="clumped")) & mine == {beta["id"]}  # in the notes
    # In the sample (a term with letters no hex id holds: "a7" alone is in some jobs' ids).
    assert ids(jobs(api, q="al-a7")) & mine == {alpha["id"]}
    by_id = jobs(api, q=beta["id"][:8]).json()["items"]
    assert {item["id"] for item in by_id} & mine == {beta["id"]}, (beta["id"], by_id)  # in the id
    assert ids(jobs(api, q="100%_")) & mine == {alpha["id"]}  # % and _ are themselves
    assert ids(jobs(api, q="0%")) & mine == {alpha["id"]}
    assert ids(jobs(api, q="%")) & mine == {alpha["id"]}
    assert ids(jobs(api, name="alpha")) & mine == {alpha["id"], evaluation["id"]}
    assert ids(jobs(api, sample="VIAL-B")) & mine == {beta["id"]}
    assert ids(jobs(api, name="alpha", kind="evaluate")) & mine == {evaluation["id"]}
    assert ids(jobs(api, kind=["evaluate", "scrape"], q="alpha")) & mine == {alpha["id"], evaluation["id"]}
    window = {"since": before.isoformat(), "until": after.isoformat()}
    assert ids(jobs(api, **window)) >= mine
    assert not ids(jobs(api, since=after.isoformat().replace("+00:00", "Z"))) & mine
    assert not ids(jobs(api, until=before.isoformat())) & mine
    local = before.astimezone(datetime.now().astimezone().tzinfo).isoformat()  # another offset, same moment
    assert ids(jobs(api, since=local)) >= mine

    done_with(api, beta, evaluation)
    api.wait(beta["id"], "aborted")
    states = jobs(api, state=["aborted", "failed"], q="vial")
    assert beta["id"] in ids(states) and alpha["id"] not in ids(states)
    assert all(item["state"] in ("aborted", "failed") for item in states.json()["items"])
    assert ids(jobs(api, state="aborted,failed", q="vial")) == ids(states)  # comma-separated too
    assert jobs(api, q="vial").json()["count"] >= 2
    done_with(api, alpha)


@pytest.mark.parametrize(
    ("query", "field", "says"),
    [
        ({"since": "2026-05-01T08:00:00"}, "since", "time zone"),
        ({"until": "yesterday"}, "until", "ISO 8601"),
        ({"since": "2026-05-02T00:00:00Z", "until": "2026-05-01T00:00:00Z"}, "until", "before since"),
        ({"state": "stuck"}, "state", "needs_attention"),
        ({"kind": "training"}, "kind", "train, scrape, evaluate"),
        ({"q": "x" * 201}, "q", "at most 200"),
    ],
)
def test_bad_filters_say_what_to_write(api: Api, query: dict[str, str], field: str, says: str) -> None:
    response = jobs(api, **query)
    assert response.status_code == 422, response.text
    problems = response.json()["detail"]
    assert any(p["loc"] == ["query", field] and says in p["msg"] for p in problems), problems


def _datetimes(value: Any, path: str = "") -> Iterator[tuple[str, str]]:
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _datetimes(item, f"{path}.{key}")
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from _datetimes(item, f"{path}[{index}]")
    elif isinstance(value, str) and ISO_ANY.match(value):
        yield path, value


def test_every_date_the_api_gives_carries_its_time_zone(api: Api) -> None:
    job = api.wait(submit(api, name="dated").json()["id"], "succeeded", timeout=180)
    answers = {
        "job": api.job(job["id"]),
        "list": jobs(api).json(),
        "events": api.events(job["id"]),
        "files": api.client.get(f"/api/jobs/{job['id']}/files").json(),
        "health": api.client.get("/api/health").json(),
    }
    found = [(f"{name}{path}", value) for name, answer in answers.items() for path, value in _datetimes(answer)]
    assert any(path.startswith("job.") for path, _ in found) and any(p.startswith("files") for p, _ in found)
    naive = [(path, value) for path, value in found if not ISO_WITH_ZONE.match(value)]
    assert not naive, naive


def test_details_survive_the_schema_migration_from_0004(tmp_path: Path) -> None:
    """A database made before job details gains them empty, and takes them from then on."""
    from alembic import command

    from server.db import alembic_config, make_engine

    settings = make_settings(tmp_path / "data")
    settings.data_dir.mkdir(parents=True)
    engine = make_engine(settings.sqlalchemy_url)
    config = alembic_config()
    with engine.begin() as connection:
        config.attributes["connection"] = connection
        command.upgrade(config, "0004")
    engine.dispose()
    with running_service(settings) as fresh:
        assert fresh.client.get("/api/health").json()["schema_revision"] == "0005"
        job = submit(fresh, kind="evaluate", params={"episodes": 1}, name="after the upgrade").json()
        assert ids(jobs(fresh, q="upgrade")) == {job["id"]}
        assert fresh.job(job["id"])["name"] == "after the upgrade"
        done_with(fresh, job)
    kill_leftover_workers(settings)
