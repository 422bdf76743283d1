"""A finished scraping run tells a chemist, beside its state, when a force limit cut its passes and
when it recovered less powder than its target, and says nothing more when it met it within its
limits: on the run's page and in the jobs list."""

from __future__ import annotations

from typing import Any

from playwright.sync_api import expect

from tests.e2e.conftest import Service, screenshot, sign_in_as
from tests.server.conftest import SMALL_SCRAPE

# The scripted controller on 2 regions x 1 pass recovers about a fifth of the powder; a |Fz| limit of
# 0.5 N cuts every pass at its first touch of the wall.
ALL_CUT = {**SMALL_SCRAPE, "force_limit_n": 0.5}
MODEST = {**SMALL_SCRAPE, "powder_target": 0.1}


def test_a_run_that_missed_its_powder_target_says_so_beside_its_state(page: Any, service: Service) -> None:
    job = service.api.wait(service.api.submit("scrape", ALL_CUT)["id"], "succeeded")
    result = job["result"]
    assert result["target_met"] is False and result["powder_target"] == 0.95 and result["passes_cut"] == 2
    assert job["exit_reason"].startswith(
        "all selected regions scraped with warnings: 2 of 2 passes cut by the force limit (|Fz| over 0.5 N: 2); only "
    )
    assert "(target 95 %): 2 of 2 passes were cut by the force limit (|Fz| 0.5 N)" in job["exit_reason"]

    page.goto(f"/#/jobs/{job['id']}")
    expect(page.get_by_test_id("state")).to_have_text("succeeded")
    recovered = f"{result['powder_recovered'] * 100:.1f} %"
    badge = page.locator("h1").get_by_test_id("target-not-met")
    expect(badge).to_be_visible()
    expect(badge).to_have_text(f"target not met · {recovered} recovered, target 95 %")
    expect(page.locator("h1").get_by_test_id("passes-cut")).to_have_text("2 of 2 passes cut")
    expect(page.get_by_test_id("result-target")).to_have_text("95 %: not met (passes were cut by a force limit)")
    expect(page.get_by_test_id("result")).to_contain_text("2 cut by the force limit")
    expect(page.locator(".exit-reason")).to_contain_text("2 of 2 passes were cut by the force limit")
    missed = page.get_by_test_id("event-log").locator("li", has_text="powder target missed")
    expect(missed).to_have_attribute("data-severity", "warning")
    screenshot(page, "scrape-target-not-met")

    page.goto("/#/")
    row = page.locator(f'tr[data-job="{job["id"]}"]')
    expect(row.get_by_test_id("state")).to_have_text("succeeded")
    expect(row.get_by_test_id("target-not-met")).to_contain_text("target not met")
    expect(row.get_by_test_id("passes-cut")).to_have_text("2 of 2 passes cut")


def test_a_run_that_met_its_target_shows_nothing_extra(page: Any, service: Service) -> None:
    job = service.api.wait(service.api.submit("scrape", MODEST)["id"], "succeeded")
    assert job["result"]["target_met"] is True and job["exit_reason"] == "all selected regions scraped"

    page.goto(f"/#/jobs/{job['id']}")
    expect(page.get_by_test_id("state")).to_have_text("succeeded")
    expect(page.get_by_test_id("result-target")).to_have_text("10 %: met")
    expect(page.get_by_test_id("target-not-met")).to_have_count(0)
    expect(page.get_by_test_id("passes-cut")).to_have_count(0)
    page.goto("/#/")
    row = page.locator(f'tr[data-job="{job["id"]}"]')
    expect(row.get_by_test_id("state")).to_have_text("succeeded")
    expect(row.get_by_test_id("target-not-met")).to_have_count(0)


def test_a_run_whose_powder_came_off_over_a_force_limit_says_its_passes_were_cut(page: Any, service: Service) -> None:
    job = service.api.wait(service.api.submit("scrape", {**ALL_CUT, "powder_target": 0.0})["id"], "succeeded")
    assert job["result"]["target_met"] is False and job["result"]["passes_cut"] == 2
    page.goto(f"/#/jobs/{job['id']}")
    expect(page.locator("h1").get_by_test_id("passes-cut")).to_have_text("2 of 2 passes cut")
    expect(page.get_by_test_id("target-not-met")).to_have_count(0)  # the powder is not what fell short
    expect(page.get_by_test_id("result-target")).to_have_text("0 %: not met (passes were cut by a force limit)")
    expect(page.locator(".exit-reason")).to_contain_text("but not within the force limits")
    cut = page.get_by_test_id("event-log").locator("li", has_text="passes cut by a force limit")
    expect(cut).to_have_attribute("data-severity", "warning")


def test_the_form_offers_the_powder_target_with_its_default(page: Any, service: Service) -> None:
    sign_in_as(page, "operator")
    page.goto("/#/new/scrape")
    expect(page.get_by_label("Powder target (fraction)")).to_have_value("0.95")
    page.get_by_label("Powder target (fraction)").fill("1.5")
    page.get_by_test_id("submit").click()
    expect(page.locator('[data-field="powder_target"] .field-error')).to_contain_text("must be at most 1")
