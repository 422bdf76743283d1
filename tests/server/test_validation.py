"""Bad requests are 422s that name the field and say why; nothing is queued for them."""

from __future__ import annotations

import json
import unicodedata
from typing import Any

import pytest
from hypothesis import HealthCheck, assume, given
from hypothesis import settings as hypothesis_settings
from hypothesis import strategies as st

from server.api.errors import ErrorResponse, validation_problems
from server.jobs.params import TrainParams
from tests.server.conftest import SMALL_SCRAPE, Api, auth
from workflows.training.evaluation import EvaluateParams


def _post(api: Api, body: Any) -> Any:
    return api.client.post("/api/jobs", json=body, headers=auth("operator"))


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ({"kind": "scrape", "params": {"regions": 0}}, "regions", "greater than or equal to 1"),
        ({"kind": "scrape", "params": {"passes": 21}}, "passes", "less than or equal to 20"),
        ({"kind": "scrape", "params": {"force_limit_n": -5}}, "force_limit_n", "greater than 0"),
        ({"kind": "scrape", "params": {"powder_target": 95}}, "powder_target", "less than or equal to 1"),
        ({"kind": "scrape", "params": {"powder_target": -0.1}}, "powder_target", "greater than or equal to 0"),
        ({"kind": "scrape", "params": {"powder_target": "most"}}, "powder_target", "valid number"),
        ({"kind": "scrape", "params": {"vial": {"inner_radius": 0.5}}}, "inner_radius", "less than or equal"),
        ({"kind": "scrape", "params": {"regions": 4, "faults": [{"region": 9, "pass": 0}]}}, "", "outside the run"),
        ({"kind": "scrape", "params": {"colour": "red"}}, "colour", "Extra inputs are not permitted"),
        (
            {"kind": "scrape", "params": {"policy": "/etc/passwd"}},
            "policy",
            "'paper_v0', 'force_v1', 'scripted' or 'job:",
        ),
        ({"kind": "scrape", "params": {"policy": "job:nosuchjob"}}, "policy", "no training job 'nosuchjob'"),
        (
            {"kind": "evaluate", "params": {"policy": "scripted"}},
            "policy",
            "be 'default', 'paper_v0', 'force_v1' or 'job:",
        ),
        ({"kind": "evaluate", "params": {"episodes": 0}}, "episodes", "greater than or equal to 1"),
        ({"kind": "train", "params": {"algo": "ppo"}}, "algo", "'tqc' or 'sac'"),
        ({"kind": "train", "params": {"preset": "huge"}}, "", "unknown preset 'huge'"),
        ({"kind": "train", "params": {"env_id": "PandaReach-v3"}}, "env_id", "unknown env_id"),
        ({"kind": "train", "params": {"seeds": [1, 1]}}, "", "seeds must be distinct"),
        ({"kind": "train", "params": {"hyperparams": {"batch_size": 0}}}, "batch_size", "greater than or equal to 1"),
        ({"kind": "dance", "params": {}}, "", "'train', 'scrape', 'evaluate'"),
        ({"params": {}}, "", "kind"),
        ({"kind": "scrape", "params": "everything"}, "params", "valid dictionary"),
    ],
)
def test_bad_parameters_are_422_naming_the_field(service: Api, body: Any, field: str, words: str) -> None:
    response = _post(service, body)
    assert response.status_code == 422, response.text
    errors = response.json()["detail"]
    assert any(words in e["msg"] or words in str(e.get("loc")) for e in errors), errors
    if field:
        assert any(field in [str(part) for part in e["loc"]] for e in errors), errors
    assert service.client.get("/api/jobs").json()["count"] == 0  # nothing queued


def test_malformed_json_is_422_not_500(service: Api) -> None:
    response = service.client.post(
        "/api/jobs", content=b"{not json", headers={**auth("operator"), "content-type": "application/json"}
    )
    assert response.status_code == 422
    assert "JSON" in response.text


def test_a_policy_from_a_running_or_failed_training_job_is_refused(service: Api) -> None:
    train = service.submit("train", {"preset": "cpu", "steps": 50_000, "eval": {"every": 10_000, "episodes": 1}})
    response = _post(service, {"kind": "evaluate", "params": {"policy": f"job:{train['id']}"}})
    assert response.status_code == 422
    assert "has no policy.zip yet" in response.json()["detail"][0]["msg"]
    service.post(train["id"], "abort")
    service.wait(train["id"], "aborted", timeout=60)


def test_the_papers_curriculum_is_named_and_expanded_over_the_steps(service: Api) -> None:
    stages = service.client.get("/api/curricula/paper", params={"steps": 1000}).json()
    assert [(s["name"], s["max_steps"], s["promote_at"]) for s in stages] == [
        ("top_of_vial", 500, 0.9),
        ("outside", 500, None),
    ]
    job = service.submit("train", {"curriculum": "paper", "steps": 1000, "eval": {"every": 500, "episodes": 1}})
    assert job["params"]["curriculum"] == stages  # the record holds what runs, not the name
    service.post(job["id"], "abort")
    service.wait(job["id"], "aborted", timeout=60)
    assert service.client.get("/api/curricula/paper", params={"steps": 1}).status_code == 422


def _post_raw(api: Api, body: str) -> Any:
    """A body as written: NaN and Infinity are what Python's json (and JavaScript's JSON.parse) refuse to send."""
    return api.client.post(
        "/api/jobs", content=body.encode(), headers={**auth("operator"), "content-type": "application/json"}
    )


def _strict_json(text: str) -> Any:
    def refuse(constant: str) -> Any:
        raise AssertionError(f"the response holds {constant}, which is not JSON: {text[:300]}")

    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ('{"kind": "scrape", "params": {"regions": NaN}}', "regions"),
        ('{"kind": "scrape", "params": {"force_limit_n": Infinity}}', "force_limit_n"),
        ('{"kind": "scrape", "params": {"total_force_limit_n": -Infinity}}', "total_force_limit_n"),
        ('{"kind": "scrape", "params": {"powder_target": NaN}}', "powder_target"),
        ('{"kind": "scrape", "params": {"vial": {"inner_radius": NaN}}}', "inner_radius"),
        ('{"kind": "scrape", "params": {"powder": {"contact_threshold": 1e400}}}', "contact_threshold"),
        ('{"kind": "scrape", "params": {"faults": [{"region": 0, "pass": 0, "after_steps": 1e400}]}}', "after_steps"),
        ('{"kind": "scrape", "params": {"only_regions": [0, NaN]}}', "only_regions"),
        ('{"kind": "scrape", "params": NaN}', "params"),
        ('{"kind": "train", "params": {"hyperparams": {"learning_rate": NaN}}}', "learning_rate"),
        ('{"kind": "train", "params": {"hyperparams": {"ent_coef": Infinity}}}', "ent_coef"),
        ('{"kind": "train", "params": {"eval": {"episodes": 1e400}}}', "episodes"),
        ('{"kind": "train", "params": {"steps": -1e400}}', "steps"),
        ('{"kind": "train", "params": {"seeds": [0, NaN]}}', "seeds"),
        ('{"kind": "train", "params": {"env_kwargs": {"vial": {"height": -Infinity}}}}', "env_kwargs.vial.height"),
        (
            '{"kind": "train", "params": {"curriculum": [{"name": "a", "max_steps": 10, "promote_at": NaN, '
            '"start": {"low": [0, 0, 0.05], "high": [0, 0, 0.05]}}]}}',
            "promote_at",
        ),
        ('{"kind": "evaluate", "params": {"episodes": NaN}}', "episodes"),
        ('{"kind": "evaluate", "params": {"env_kwargs": {"scraper": {"length": Infinity}}}}', "env_kwargs.scraper"),
        ('{"kind": "evaluate", "params": {"env_kwargs": {"start": {"low": [NaN, 0, 0], "high": [0, 0, 0]}}}}', "start"),
    ],
)
def test_non_finite_numbers_are_422_naming_the_field(service: Api, body: str, field: str) -> None:
    response = _post_raw(service, body)
    assert response.status_code == 422, response.text
    errors = _strict_json(response.text)["detail"]
    named = [e for e in errors if field in [str(part) for part in e["loc"]] or field in e["msg"]]
    assert named, errors
    assert any("finite number" in e["msg"] or e["type"] == "model_type" for e in named), errors
    assert service.client.get("/api/jobs").json()["count"] == 0  # nothing stored


def _count(api: Api) -> int:
    return int(api.client.get("/api/jobs").json()["count"])


def test_a_huge_submission_is_413_before_it_is_parsed(service: Api) -> None:
    service.submit("scrape", SMALL_SCRAPE)
    body = json.dumps({"kind": "scrape", "params": {"only_regions": list(range(2_000_000))}})
    response = service.client.post(
        "/api/jobs", content=body, headers={**auth("operator"), "content-type": "application/json"}
    )
    assert response.status_code == 413, response.text[:300]
    assert "1024 KiB" in response.json()["detail"]
    chunked = service.client.post(  # no Content-Length: counted as it arrives
        "/api/jobs",
        content=(body[i : i + 65_536].encode() for i in range(0, len(body), 65_536)),
        headers={**auth("operator"), "content-type": "application/json"},
    )
    assert chunked.status_code == 413, chunked.text[:300]
    assert _count(service) == 1


@pytest.mark.parametrize(
    ("params", "field", "words"),
    [
        ({"only_regions": list(range(150_000))}, "only_regions", "at most 96 items"),  # under 1 MiB
        ({"only_regions": [0] * 97}, "only_regions", "at most 96 items"),
        ({"regions": 4, "only_regions": [1, 2, 1]}, "only_regions", "regions [1] are given more than once"),
        ({"regions": 4, "only_regions": [0, 1, 2, 3, 4]}, "", "region 4 does not exist"),
        ({"faults": [{"region": 0, "pass": 0}] * 2}, "faults", "more than one fault at (region, pass) [(0, 0)]"),
        ({"faults": [{"region": 0, "pass": 0}] * 65}, "faults", "at most 64 items"),
        ({"policy": "job:" + "x" * 5000}, "policy", "at most 4096 characters"),
    ],
)
def test_scrape_lists_are_bounded_and_distinct(service: Api, params: dict[str, Any], field: str, words: str) -> None:
    response = _post(service, {"kind": "scrape", "params": params})
    assert response.status_code == 422, response.text[:300]
    assert len(response.content) < 4096  # the refused input is not echoed back
    errors = response.json()["detail"]
    assert any(words in e["msg"] for e in errors), errors
    if field:
        assert any(field in e["loc"] for e in errors), errors
    assert _count(service) == 0


STAGE = {"name": "s", "max_steps": 10, "start": {"low": [0, 0.006, 0.05], "high": [0, 0.006, 0.05]}}


@pytest.mark.parametrize(
    ("kind", "params", "field"),
    [
        ("train", {"curriculum": [STAGE] * 17}, "curriculum"),
        ("train", {"seeds": list(range(33))}, "seeds"),
        ("train", {"hyperparams": {"net_arch": [64] * 9}}, "net_arch"),
        ("train", {"env_kwargs": {f"k{i}": {} for i in range(1000)}}, "env_kwargs"),
        ("train", {"hyperparams": {"learning_starts": 10**12}}, "learning_starts"),
        ("train", {"checkpoint_every": 10**12}, "checkpoint_every"),
        ("train", {"device": "cuda:" + "9" * 100}, "device"),
        ("evaluate", {"env_kwargs": {f"k{i}": {} for i in range(1000)}}, "env_kwargs"),
        ("evaluate", {"env_id": "x" * 1000}, "env_id"),
    ],
)
def test_every_list_and_mapping_is_bounded(service: Api, kind: str, params: dict[str, Any], field: str) -> None:
    response = _post(service, {"kind": kind, "params": params})
    assert response.status_code == 422, response.text[:300]
    assert len(response.content) < 4096
    assert any(field in e["loc"] for e in response.json()["detail"]), response.text
    assert _count(service) == 0


def test_a_422_lists_at_most_fifty_errors(service: Api) -> None:
    params = {f"unknown_{i}": 1 for i in range(500)}  # one error each
    response = _post(service, {"kind": "scrape", "params": params})
    assert response.status_code == 422
    errors = response.json()["detail"]
    assert len(errors) == 51 and errors[-1]["msg"] == "and 450 more errors: fix these first"


def test_env_kwargs_are_kept_as_parsed_not_as_sent() -> None:
    sent = {"vial": {"inner_radius": "0.0100" + "0" * 10_000}, "goal_height": (0.004, 0.006)}
    for params in (EvaluateParams(env_kwargs=sent), TrainParams(env_kwargs=sent)):
        assert params.env_kwargs == {"vial": {"inner_radius": 0.01}, "goal_height": [0.004, 0.006]}


# -- hostile text: lone UTF-16 surrogates, control characters, line and paragraph separators ----------

# What a JSON body may carry that no response can echo as it is: a lone surrogate ("\ud800", as its
# JSON escape: UTF-8 cannot hold it), and what breaks a one-line field (Cc, Zl, Zp).
_ANY_CHARACTER = st.characters(exclude_categories=())  # surrogates too
_HOSTILE_CHARACTER = st.characters(categories=["Cs", "Cc", "Zl", "Zp"])
_SURROGATE = st.characters(categories=["Cs"])


def _hostile(bad: st.SearchStrategy[str] = _HOSTILE_CHARACTER) -> st.SearchStrategy[str]:
    """``a...b`` with at least one character of ``bad`` inside (so that trimming cannot drop it)."""
    piece = st.text(_ANY_CHARACTER, max_size=8)
    return st.builds(lambda left, char, right: f"a{left}{char}{right}b", piece, bad, piece)


def _as_received(value: Any) -> Any:
    """What the service parses from ``value`` sent as JSON: two surrogates side by side are one character."""
    return json.loads(json.dumps(value))


def _breaks_a_line(text: str) -> bool:
    return any(unicodedata.category(char) in ("Cs", "Cc", "Zl", "Zp") for char in text)


def _has_surrogate(text: str) -> bool:
    return any(unicodedata.category(char) == "Cs" for char in text)


# Where the text goes: (method, body of that text, the loc part the 422 names, what it must hold).
HOSTILE_PLACES: dict[str, tuple[str, Any, str, Any]] = {
    "name": ("post", lambda text: {"kind": "scrape", "name": text}, "name", _breaks_a_line),
    "sample": ("post", lambda text: {"kind": "scrape", "sample": text}, "sample", _breaks_a_line),
    "notes": ("post", lambda text: {"kind": "scrape", "notes": text}, "notes", _has_surrogate),
    "policy": ("post", lambda text: {"kind": "scrape", "params": {"policy": text}}, "policy", None),
    "params key": ("post", lambda text: {"kind": "scrape", "params": {text: 1}}, "params", None),
    "env_kwargs key": (
        "post",
        lambda text: {"kind": "evaluate", "params": {"env_kwargs": {text: 1}}},
        "env_kwargs",
        None,
    ),
    "kind": ("post", lambda text: {"kind": text}, "body", None),
    "PATCH name": ("patch", lambda text: {"name": text}, "name", _breaks_a_line),
    "PATCH notes": ("patch", lambda text: {"notes": text}, "notes", _has_surrogate),
}


@pytest.mark.parametrize("place", HOSTILE_PLACES.values(), ids=HOSTILE_PLACES.keys())
def test_hostile_text_anywhere_is_a_422_that_says_what_to_change(
    service: Api, place: tuple[str, Any, str, Any]
) -> None:
    """A lone surrogate, a control character or a line separator, in a value or a key, is a 422 whose
    body is valid UTF-8 JSON naming the field, never a 500 (the handler echoed what it could not encode)."""
    method, body_of, field, refused = place
    url = "/api/jobs"
    if method == "patch":
        job = _post(service, {"kind": "scrape", "params": SMALL_SCRAPE, "name": "target"})
        assert job.status_code == 201, job.text
        url = f"/api/jobs/{job.json()['id']}"
    surrogates_only = refused is _has_surrogate

    @given(text=_hostile(_SURROGATE if surrogates_only else _HOSTILE_CHARACTER))
    @hypothesis_settings(max_examples=40, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    def check(text: str) -> None:
        if refused is not None:
            assume(refused(_as_received(text)))
        body = json.dumps(body_of(text)).encode()  # the JSON escape \ud800, as a client sends it
        response = service.client.request(
            method, url, content=body, headers={**auth("operator"), "content-type": "application/json"}
        )
        assert response.status_code == 422, response.text
        problems = _strict_json(response.content.decode("utf-8"))["detail"]
        named = [p for p in problems if field in [str(part) for part in p["loc"]]]
        assert named and all(isinstance(p["msg"], str) and p["msg"] for p in named), problems
        if _has_surrogate(_as_received(text)) and field not in ("body", "policy", "params", "env_kwargs"):
            assert any("lone UTF-16 surrogate" in p["msg"] for p in named), problems
        elif refused is _breaks_a_line and not _has_surrogate(_as_received(text)):
            assert any("must be one line" in p["msg"] for p in named), problems

    try:
        check()
    finally:
        if method == "patch":
            service.post(url.rsplit("/", 1)[1], "abort")
    if method == "post":
        assert _count(service) == 0  # nothing stored
    else:
        assert service.job(url.rsplit("/", 1)[1])["name"] == "target"  # nothing changed


@pytest.mark.parametrize(
    ("field", "value"),
    [("name", "a\ud800b"), ("sample", "\udfffV-12"), ("notes", "stuck\ud83d at the bottom")],
)
def test_a_lone_surrogate_in_an_otherwise_valid_job_is_refused_saying_so(service: Api, field: str, value: str) -> None:
    body = {"kind": "scrape", "params": SMALL_SCRAPE, field: value}
    response = _post_raw(service, json.dumps(body))
    assert response.status_code == 422, response.text
    problem = next(p for p in _strict_json(response.text)["detail"] if p["loc"][-1] == field)
    assert "lone UTF-16 surrogate" in problem["msg"] and "send the text as UTF-8" in problem["msg"], problem
    assert problem["input"] == value.encode("utf-8", "backslashreplace").decode()  # shown as its escape
    assert _count(service) == 0


_JSONISH = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(_ANY_CHARACTER, max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(_ANY_CHARACTER, max_size=6), inner, max_size=4),
    max_leaves=12,
)
_ERROR = st.fixed_dictionaries(
    {
        "loc": st.lists(st.integers() | st.text(_ANY_CHARACTER, max_size=10), max_size=4),
        "msg": st.text(_ANY_CHARACTER, max_size=40),
        "type": st.text(_ANY_CHARACTER, max_size=12) | st.just("string_unicode"),
    },
    optional={"input": _JSONISH, "ctx": st.dictionaries(st.text(_ANY_CHARACTER, max_size=6), _JSONISH, max_size=3)},
)


@given(errors=st.lists(_ERROR, max_size=60))
@hypothesis_settings(max_examples=300, deadline=None, database=None)
def test_every_422_body_is_encodable_whatever_its_errors_hold(errors: list[dict[str, Any]]) -> None:
    """The 422 handler's inputs (each error's loc, msg, type, ctx and input) with any text in them,
    lone surrogates and control characters included, render to strict UTF-8 JSON."""
    body = ErrorResponse({"detail": validation_problems(errors)}, status_code=422).body
    problems = _strict_json(bytes(body).decode("utf-8"))["detail"]
    assert len(problems) == min(len(errors), 50) + (len(errors) > 50)
    assert all(isinstance(p["msg"], str) and isinstance(p["loc"], list) for p in problems)
