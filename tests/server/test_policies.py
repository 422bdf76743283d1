"""The shipped policies by name: listed for the dashboard, each accepted by scraping and evaluation
jobs, and an unknown name refused with the choices."""

import pytest

from server.jobs.params import JobKind, PolicyRefError, TrainedPolicyRef, validate_params
from tests.server.conftest import Api, auth
from workflows.policies import DEFAULT_POLICY_NAME, SHIPPED_POLICIES


def no_training_jobs(ref: TrainedPolicyRef) -> str:
    return f"no training job {ref.job_id!r}"


def test_the_shipped_policies_are_listed_with_the_default_marked(service: Api) -> None:
    response = service.client.get("/api/policies", headers=auth("viewer"))
    assert response.status_code == 200, response.text
    listed = response.json()
    assert [p["name"] for p in listed] == list(SHIPPED_POLICIES)
    assert [p["name"] for p in listed if p["default"]] == [DEFAULT_POLICY_NAME]
    assert all(p["description"] for p in listed)
    assert all(SHIPPED_POLICIES[p["name"]].path.is_file() for p in listed)


@pytest.mark.parametrize("kind", [JobKind.scrape, JobKind.evaluate])
def test_every_shipped_policy_can_be_named_by_a_job(kind: JobKind) -> None:
    for name in ["default", *SHIPPED_POLICIES]:
        public, worker = validate_params(kind, {"policy": name}, no_training_jobs)
        assert public["policy"] == name and worker["policy"] == name  # the worker resolves names itself


def test_an_unknown_policy_name_is_refused_with_the_choices() -> None:
    with pytest.raises(PolicyRefError) as err:
        validate_params(JobKind.evaluate, {"policy": "paper_v9"}, no_training_jobs)
    assert err.value.field == "policy"
    for name in ["default", *SHIPPED_POLICIES]:
        assert f"'{name}'" in str(err.value)


def test_a_scraping_job_is_recorded_in_its_policys_world_under_what_the_client_set() -> None:
    given = {"policy": "force_v1", "scraper": {"length": 0.17}}
    public, worker = validate_params(JobKind.scrape, given, no_training_jobs)
    assert public["scraper"]["blade_stiffness"] == 700.0 and public["scraper"]["length"] == 0.17
    assert worker["scraper"] == public["scraper"]  # the worker runs the scene the job's record shows
    own = validate_params(JobKind.scrape, {"policy": "force_v1", "scraper": {"blade_stiffness": 300}}, no_training_jobs)
    assert own[0]["scraper"]["blade_stiffness"] == 300.0  # what the client sets wins
    rigid = validate_params(JobKind.scrape, {"policy": "paper_v0"}, no_training_jobs)
    assert rigid[0]["scraper"]["blade_stiffness"] is None  # a policy that learnt on the rigid blade


def test_an_api_submission_of_a_scraping_job_shows_its_policys_world(service: Api) -> None:
    job = service.submit("scrape", {"policy": "force_v1", "regions": 24, "passes": 1, "only_regions": [0]})
    assert job["params"]["scraper"]["blade_stiffness"] == 700.0
    done = service.wait(job["id"], "succeeded")
    assert done["result"]["world_differences"] == []  # it ran in the world its policy learnt in
    assert "policy_world_differs" not in [e["kind"] for e in service.events(job["id"])]
