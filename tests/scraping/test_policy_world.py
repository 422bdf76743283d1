"""A policy carries the world it learnt in: a scraping run, an evaluation and a job take the policy's
vial, scraper and powder where they leave them out (deep-merged, so a scraper given without its blade
keeps the policy's blade), and a run whose scene differs from the policy's says so."""

from __future__ import annotations

from workflows.policies import SHIPPED_POLICIES, deep_merge, policy_world
from workflows.scraping.params import ScrapeParams, with_policy_world, world_differences
from workflows.scraping.runner import run_scrape

FLEXIBLE = "force_v1"  # learnt with scraper.blade_stiffness 700 (its manifest's env_kwargs)


def test_a_shipped_policy_says_the_world_it_learnt_in() -> None:
    assert policy_world(FLEXIBLE)["scraper"] == {"blade_stiffness": 700.0}
    assert policy_world("paper_v0") == {} and policy_world("scripted") == {}
    assert policy_world(SHIPPED_POLICIES[FLEXIBLE].path) == policy_world(FLEXIBLE)
    assert policy_world("/no/such/policy.zip") == {}  # loading it says what is wrong, not this


def test_the_merge_is_deep_and_what_the_run_sets_wins() -> None:
    world = policy_world(FLEXIBLE)
    bare = with_policy_world(ScrapeParams(policy=FLEXIBLE), world)
    assert bare.scraper.blade_stiffness == 700.0
    sized = with_policy_world(ScrapeParams.model_validate({"policy": FLEXIBLE, "scraper": {"length": 0.17}}), world)
    assert sized.scraper.blade_stiffness == 700.0 and sized.scraper.length == 0.17  # the blade is kept
    assert world_differences(sized, world) == []
    rigid = ScrapeParams.model_validate({"policy": FLEXIBLE, "scraper": {"blade_stiffness": 300}})
    assert with_policy_world(rigid, world).scraper.blade_stiffness == 300.0
    assert world_differences(rigid, world) == ["scraper.blade_stiffness 300 (the policy learnt with 700)"]
    again = with_policy_world(bare, world)
    assert again == bare  # applied twice, nothing changes
    assert deep_merge({"a": {"b": 1, "c": 2}}, {"a": {"c": 3}, "d": 4}) == {"a": {"b": 1, "c": 3}, "d": 4}


def test_a_run_of_a_policy_scrapes_in_its_world_and_says_when_it_does_not() -> None:
    summary = run_scrape(ScrapeParams(policy=FLEXIBLE, regions=24, passes=1, only_regions=[0]))
    assert summary["params"]["scraper"]["blade_stiffness"] == 700.0  # the scene that ran
    assert summary["world_differences"] == [] and "policy_world_differs" not in [e["kind"] for e in summary["events"]]

    given = {"policy": FLEXIBLE, "regions": 24, "passes": 1, "only_regions": [0], "scraper": {"blade_stiffness": 300}}
    other = run_scrape(ScrapeParams.model_validate(given))
    assert other["params"]["scraper"]["blade_stiffness"] == 300.0
    (said,) = [e for e in other["events"] if e["kind"] == "policy_world_differs"]
    assert "scraper.blade_stiffness 300 (the policy learnt with 700)" in said["message"]
    assert said["differences"] == other["world_differences"]
