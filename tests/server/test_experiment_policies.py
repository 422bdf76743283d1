"""Policies from experiments: after a 2-seed training job, each seed (``job:<id>/seed:<n>``) and the
best one (``job:<id>/best``) are listed by /api/policies and accepted by evaluations and scraping
runs; a reference that names nothing usable is refused with what could be named. One short
experiment is trained for the whole module."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from server.jobs.params import TrainedPolicyRef, parse_job_policy
from tests.server.conftest import Api, auth, kill_leftover_workers, make_settings, running_service
from tests.server.test_training_jobs import TINY

# Trains models with SB3.
pytestmark = pytest.mark.training

KEPT_MEASURED = {**TINY["eval"], "final_episodes": 2}


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Api, dict[str, Any]]]:
    settings = make_settings(tmp_path_factory.mktemp("experiment") / "data")
    try:
        with running_service(settings) as api:
            response = api.client.post(
                "/api/jobs",
                # Each seed's kept policy measured on 2 fresh episodes at its end (eval.final_episodes).
                json={"kind": "train", "params": {**TINY, "seeds": [0, 1], "eval": KEPT_MEASURED}, "name": "two seeds"},
                headers=auth("operator"),
            )
            assert response.status_code == 201, response.text
            yield api, api.wait(response.json()["id"], "succeeded", timeout=1200)
    finally:
        kill_leftover_workers(settings)


def refusal(api: Api, kind: str, policy: str) -> str:
    params = {"policy": policy, "episodes": 1} if kind == "evaluate" else {"policy": policy, "regions": 1, "passes": 1}
    response = api.client.post("/api/jobs", json={"kind": kind, "params": params}, headers=auth("operator"))
    assert response.status_code == 422, response.text
    problem = response.json()["detail"][0]
    assert problem["loc"] == ["body", "params", "policy"], problem
    return str(problem["msg"])


def test_the_references_parse() -> None:
    assert parse_job_policy("job:abc123") == TrainedPolicyRef("abc123")
    assert parse_job_policy("job:abc123/seed:4") == TrainedPolicyRef("abc123", seed=4)
    assert parse_job_policy("job:abc123/best") == TrainedPolicyRef("abc123", best=True)
    assert str(TrainedPolicyRef("abc123", seed=4)) == "job:abc123/seed:4"
    for bad in ("job:", "job:abc/seed:", "job:abc/seed:x", "job:abc/worst", "job:a b", "job:abc/best/seed:1"):
        assert parse_job_policy(bad) is None, bad


def test_every_seed_and_the_best_are_listed(trained: tuple[Api, dict[str, Any]]) -> None:
    api, job = trained
    listed = {p["name"]: p for p in api.client.get("/api/policies").json()}
    seeds = {f"job:{job['id']}/seed:0", f"job:{job['id']}/seed:1"}
    assert seeds | {f"job:{job['id']}/best"} <= set(listed)
    # A seed's success is its kept policy's on fresh episodes (what the file does), not the last evaluation's.
    assert all(row["kept_episodes"] == 2 for row in job["result"]["table"])
    finals = {row["seed"]: row["kept_success"] for row in job["result"]["table"]}
    for name in seeds:
        entry = listed[name]
        assert entry["source"] == "training" and entry["job_id"] == job["id"] and entry["job_name"] == "two seeds"
        assert entry["final_success"] == finals[f"seed_{entry['seed']}"] and not entry["best"]
        assert f"seed {entry['seed']}" in entry["description"] and "two seeds" in entry["description"]
        assert "on 2 fresh episodes" in entry["description"]
    best = listed[f"job:{job['id']}/best"]
    assert best["best"] and best["final_success"] == max(finals.values())
    assert finals[f"seed_{best['seed']}"] == max(finals.values())
    first_best = min(s for s in (0, 1) if finals[f"seed_{s}"] == max(finals.values()))
    assert best["seed"] == first_best  # of equals, the first seed
    assert api.client.get("/api/policies").json()[0]["name"] == "paper_v0"  # the shipped first


def test_a_seed_is_evaluated_and_the_best_scrapes(trained: tuple[Api, dict[str, Any]]) -> None:
    api, job = trained
    evaluation = api.client.post(
        "/api/jobs",
        json={"kind": "evaluate", "params": {"policy": f"job:{job['id']}/seed:1", "episodes": 1}},
        headers=auth("operator"),
    )
    assert evaluation.status_code == 201, evaluation.text
    assert evaluation.json()["params"]["policy"] == f"job:{job['id']}/seed:1"  # the name is kept, not the path
    scrape = api.client.post(
        "/api/jobs",
        json={"kind": "scrape", "params": {"policy": f"job:{job['id']}/best", "regions": 1, "passes": 1}},
        headers=auth("operator"),
    )
    assert scrape.status_code == 201, scrape.text
    assert api.wait(evaluation.json()["id"], "succeeded", timeout=600)["result"]["episodes"] == 1
    assert api.wait(scrape.json()["id"], "succeeded", timeout=600)["result"]["passes_done"] == 1


def test_references_that_name_nothing_usable_say_what_could_be_named(trained: tuple[Api, dict[str, Any]]) -> None:
    api, job = trained
    job_id = job["id"]
    whole = refusal(api, "evaluate", f"job:{job_id}")
    assert (
        "experiment over seeds 0, 1" in whole and f"'job:{job_id}/seed:0'" in whole and f"'job:{job_id}/best'" in whole
    )
    missing = refusal(api, "scrape", f"job:{job_id}/seed:7")
    assert "no seed 7" in missing and "its seeds are 0, 1" in missing
    assert "'job:<id>/seed:<n>'" in refusal(api, "evaluate", f"job:{job_id}/seed:one")
    assert "no training job 'nosuchjob'" in refusal(api, "evaluate", "job:nosuchjob/best")
    other = api.client.post(
        "/api/jobs", json={"kind": "train", "params": {**TINY, "seeds": [3, 4]}}, headers=auth("operator")
    ).json()
    try:
        early = refusal(api, "evaluate", f"job:{other['id']}/best")
        assert f"job {other['id']} is " in early and "once it has finished" in early
        assert "still training" in refusal(api, "evaluate", f"job:{other['id']}/seed:3")
    finally:
        api.post(other["id"], "abort")
