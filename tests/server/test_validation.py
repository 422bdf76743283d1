"""Bad requests are 422s that name the field and say why; nothing is queued for them."""

from __future__ import annotations

from typing import Any

import pytest

from tests.server.conftest import Api, auth


def _post(api: Api, body: Any) -> Any:
    return api.client.post("/api/jobs", json=body, headers=auth("operator"))


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ({"kind": "scrape", "params": {"regions": 0}}, "regions", "greater than or equal to 1"),
        ({"kind": "scrape", "params": {"passes": 21}}, "passes", "less than or equal to 20"),
        ({"kind": "scrape", "params": {"force_limit_n": -5}}, "force_limit_n", "greater than 0"),
        ({"kind": "scrape", "params": {"vial": {"inner_radius": 0.5}}}, "inner_radius", "less than or equal"),
        ({"kind": "scrape", "params": {"regions": 4, "faults": [{"region": 9, "pass": 0}]}}, "", "outside the run"),
        ({"kind": "scrape", "params": {"colour": "red"}}, "colour", "Extra inputs are not permitted"),
        ({"kind": "scrape", "params": {"policy": "/etc/passwd"}}, "policy", "'default', 'scripted' or 'job:"),
        ({"kind": "scrape", "params": {"policy": "job:nosuchjob"}}, "policy", "no training job 'nosuchjob'"),
        ({"kind": "evaluate", "params": {"policy": "scripted"}}, "policy", "policy must be 'default' or 'job:"),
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
