"""Training jobs and experiments through the API (tiny budgets, real SB3 training), and the use of
their policies by evaluation and scraping jobs."""

from __future__ import annotations

import pytest

from tests.server.conftest import Api

# Trains models with SB3.
pytestmark = pytest.mark.training

TINY = {
    "algo": "sac",
    "preset": "cpu",
    "steps": 300,
    "hyperparams": {"learning_starts": 100, "batch_size": 64},
    "eval": {"every": 150, "episodes": 2},
}


def test_an_experiment_trains_every_seed_and_aggregates_their_curves(service: Api) -> None:
    job = service.submit("train", {**TINY, "seeds": [0, 1]})
    assert job["params"]["hyperparams"]["net_arch"] == [64, 64]  # the preset filled in what was not given
    done = service.wait(job["id"], "succeeded", timeout=180)
    assert done["exit_reason"] == "2 seeds trained"
    assert [row["seed"] for row in done["result"]["table"]] == ["seed_0", "seed_1"]
    assert set(done["progress"]["seeds"]) == {"seed_0", "seed_1"}

    metrics = service.client.get(f"/api/jobs/{job['id']}/metrics").json()
    assert set(metrics["seeds"]) == {"seed_0", "seed_1"}
    for seed in metrics["seeds"].values():
        assert [e["steps"] for e in seed["evals"]] == [150, 300]
        assert seed["stages"][0]["stage"] == "main"
    curve = metrics["mean"]["success_rate"]
    assert [point["steps"] for point in curve] == [150, 300] and all(point["n"] == 2 for point in curve)
    assert len(metrics["mean"]["mean_return"]) == 2

    files = {f["path"] for f in service.client.get(f"/api/jobs/{job['id']}/files").json()}
    assert {"curve.png", "summary.md", "aggregate.json", "seed_0/policy.zip", "seed_1/metrics.jsonl"} <= files


def test_a_trained_policy_is_evaluated_and_scrapes_by_its_job_id(service: Api) -> None:
    train = service.wait(service.submit("train", TINY)["id"], "succeeded", timeout=120)
    assert train["result"]["steps"] == 300
    evaluation = service.submit("evaluate", {"policy": f"job:{train['id']}", "episodes": 2})
    assert evaluation["params"]["policy"] == f"job:{train['id']}"  # the record keeps the name, not a path
    done = service.wait(evaluation["id"], "succeeded")
    assert done["result"]["episodes"] == 2
    scrape = service.submit("scrape", {"policy": f"job:{train['id']}", "regions": 1, "passes": 1})
    finished = service.wait(scrape["id"], "succeeded")
    assert finished["result"]["passes_done"] == 1
