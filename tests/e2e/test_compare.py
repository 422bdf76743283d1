"""Comparing runs (issue 16): two or more runs of one kind picked in the jobs list, their
parameters side by side with the differences marked, and powder and forces overlaid."""

from __future__ import annotations

import re
from typing import Any

from playwright.sync_api import expect

from tests.e2e.conftest import Service, screenshot
from tests.server.conftest import SMALL_SCRAPE, auth


def named(service: Service, name: str, params: dict[str, Any], kind: str = "scrape") -> dict[str, Any]:
    response = service.api.client.post(
        "/api/jobs", json={"kind": kind, "params": params, "name": name}, headers=auth("operator")
    )
    assert response.status_code == 201, response.text
    return response.json()  # type: ignore[no-any-return]


def test_two_scraping_runs_side_by_side(page: Any, service: Service) -> None:
    one = named(service, "compare one pass", SMALL_SCRAPE)
    two = named(service, "compare two passes", {**SMALL_SCRAPE, "passes": 2})
    service.api.wait(one["id"], "succeeded", timeout=240)
    service.api.wait(two["id"], "succeeded", timeout=240)

    page.goto("/#/")
    compare = page.get_by_test_id("compare")
    expect(compare).to_be_disabled()
    page.get_by_label("Compare compare one pass").check()
    expect(compare).to_be_disabled()  # one run alone is no comparison
    page.get_by_label("Compare compare two passes").check()
    compare.click()
    expect(page).to_have_url(re.compile(rf"#/compare\?ids=({one['id']},{two['id']}|{two['id']},{one['id']})$"))

    params = page.get_by_test_id("compare-params")
    passes = params.locator('tr[data-param="passes"]')
    expect(passes).to_have_class(re.compile(r"\bdiffers\b"))
    expect(passes).to_contain_text("differs")
    expect(params.locator('tr[data-param="regions"]')).to_have_class(re.compile(r"\bsame\b"))
    expect(params.locator('tr[data-param="vial.inner_radius"]')).to_contain_text("12.5 mm")
    page.get_by_label("Show only the parameters that differ").check()
    expect(params.locator('tr[data-param="regions"]')).to_be_hidden()
    expect(passes).to_be_visible()

    charts = page.locator(".compare-charts")
    for name in ("compare one pass", "compare two passes"):
        expect(charts.locator(f'[data-series="{name}"]')).to_have_count(2)  # powder and force, one line each
    expect(page.get_by_role("row", name=re.compile("Powder recovered"))).to_contain_text("%")
    screenshot(page, "compare-scrape")


def test_two_training_runs_overlay_their_success_curves(page: Any, service: Service) -> None:
    one = service.api.wait(service.experiment_id, "succeeded", timeout=300)
    small = {"algo": "sac", "preset": "cpu", "steps": 300, "seeds": [3], "eval": {"every": 150, "episodes": 1}}
    two = service.api.wait(named(service, "compare one seed", small, kind="train")["id"], "succeeded", timeout=300)

    page.goto(f"/#/compare?ids={one['id']},{two['id']}")
    expect(page.get_by_role("heading", level=1)).to_contain_text("Compare 2")
    charts = page.locator(".compare-charts")
    expect(charts).to_contain_text("Success while learning")
    for name in (one["id"], "compare one seed"):  # an unnamed run is labelled by its id
        expect(charts.locator(f'polyline[data-series="{name}"]')).to_have_count(1)
    outcome = page.get_by_role("region", name="Outcome of each run")
    expect(outcome.get_by_role("row", name=re.compile("^Seeds"))).to_contain_text("2")
    expect(outcome.get_by_role("row", name=re.compile("Final success"))).to_contain_text("%")
    params = page.get_by_test_id("compare-params")
    expect(params.locator('tr[data-param="steps"]')).to_have_class(re.compile(r"\bdiffers\b"))
    expect(params.locator('tr[data-param="seeds"]')).to_have_class(re.compile(r"\bdiffers\b"))
    screenshot(page, "compare-train")


def test_runs_of_different_kinds_are_not_compared(page: Any, service: Service) -> None:
    scrape = service.api.submit("scrape", SMALL_SCRAPE)
    page.goto(f"/#/compare?ids={scrape['id']},{service.experiment_id}")
    expect(page.get_by_role("alert")).to_contain_text("different kinds")
