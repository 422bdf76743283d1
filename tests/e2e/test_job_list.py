"""Finding runs (issue 16): the list shows each job's name and sample and searches and filters by
the service's filters; dates carry the date and time zone (defect 18b); at 390 px wide no page
overflows sideways and "needs attention" is shown whole (defect 10)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import pytest
from playwright.sync_api import expect

from tests.e2e.conftest import Service, dashboard_tab, screenshot
from tests.server.conftest import SMALL_SCRAPE, STUCK_SCRAPE, auth

RUN_TIMEOUT = 180_000  # ms: a worker starts and runs on 2 busy cores


def submit_named(service: Service, kind: str, params: dict[str, Any], **details: str) -> dict[str, Any]:
    response = service.api.client.post(
        "/api/jobs", json={"kind": kind, "params": params, **details}, headers=auth("operator")
    )
    assert response.status_code == 201, response.text
    return response.json()  # type: ignore[no-any-return]


@pytest.fixture
def phone(browser: Any, service: Service) -> Iterator[Any]:
    for page in dashboard_tab(browser, service.url):
        page.set_viewport_size({"width": 390, "height": 844})
        yield page


def test_the_list_shows_names_and_samples_and_searches_them(page: Any, service: Service) -> None:
    first = submit_named(service, "scrape", SMALL_SCRAPE, name="Batch 7 sweep", sample="ZX-981")
    other = submit_named(service, "scrape", SMALL_SCRAPE, name="calibration", sample="QQ-100", notes="walls cloudy")
    page.goto("/#/")
    row = page.locator(f'tr[data-job="{first["id"]}"]')
    expect(row.locator('td[data-label="Run"]')).to_contain_text("Batch 7 sweep")
    expect(row.locator('td[data-label="Sample"]')).to_have_text("ZX-981")

    page.get_by_test_id("search").fill("batch 7")
    page.get_by_test_id("search").press("Enter")
    expect(page).to_have_url(re.compile(r"q=batch"))
    expect(page.locator("tr[data-job]")).to_have_count(1)
    expect(row).to_be_visible()

    page.get_by_test_id("search").fill("cloudy")  # the notes are searched too
    page.get_by_test_id("search").press("Enter")
    expect(page.locator(f'tr[data-job="{other["id"]}"]')).to_be_visible()
    expect(row).to_be_hidden()

    page.goto("/#/")
    page.get_by_text("Name, sample, dates").click()
    page.get_by_label("Sample / vial id").fill("zx-98")
    page.get_by_role("button", name="Search").click()
    expect(page.locator("tr[data-job]")).to_have_count(1)
    expect(row).to_be_visible()
    page.get_by_label("Kind").select_option("train")  # the filters combine
    expect(page.locator("tr[data-job]")).to_have_count(0)
    expect(page.locator("td.empty")).to_have_text("No jobs match these filters.")

    # A date range: up to yesterday holds none of today's jobs; from today holds them.
    page.goto("/#/")
    yesterday = page.evaluate(
        "(() => { const d = new Date(Date.now() - 86400000); return d.toLocaleDateString('en-CA'); })()"
    )
    today = page.evaluate("new Date().toLocaleDateString('en-CA')")
    page.get_by_text("Name, sample, dates").click()
    page.get_by_label("Submitted from").fill(today)
    expect(page).to_have_url(re.compile(rf"since={today}"))
    expect(row).to_be_visible()
    page.goto(f"/#/?since={yesterday}&until={yesterday}")
    expect(page.get_by_label("to", exact=True)).to_have_value(yesterday)
    expect(page.locator("tr[data-job]")).to_have_count(0)
    screenshot(page, "jobs-filtered")


def test_dates_show_the_date_and_the_time_zone(browser: Any, service: Service) -> None:
    job = service.api.submit("scrape", SMALL_SCRAPE)
    context = browser.new_context(base_url=service.url, timezone_id="Asia/Tokyo", locale="en-GB")
    try:
        page = context.new_page()
        page.goto("/#/")
        cell = page.locator(f'tr[data-job="{job["id"]}"] td[data-label="Submitted"]')
        expect(cell).to_have_text(re.compile(r"\b20\d\d\b.*\d\d:\d\d:\d\d.*(GMT\+9|JST)"))
        page.goto(f"/#/jobs/{job['id']}")
        expect(page.locator(".job-header .meta")).to_contain_text(re.compile(r"20\d\d, \d\d:\d\d:\d\d (GMT\+9|JST)"))
        expect(page.get_by_test_id("event-log").locator("time").first).to_have_text(re.compile(r"20\d\d.*(GMT\+9|JST)"))
    finally:
        context.close()


def overflow(page: Any) -> int:
    """How far the page reaches past the window's right edge, in CSS pixels."""
    return int(page.evaluate("document.documentElement.scrollWidth - document.documentElement.clientWidth"))


def test_nothing_overflows_sideways_on_a_phone(phone: Any, service: Service) -> None:
    page = phone
    stuck = service.api.submit("scrape", STUCK_SCRAPE)
    evaluation = service.api.submit("evaluate", {"episodes": 1})
    try:
        service.api.wait(stuck["id"], "needs_attention", timeout=240)
        page.goto("/#/")
        badge = page.locator(f'tr[data-job="{stuck["id"]}"]').get_by_test_id("state")
        expect(badge).to_have_text("needs attention")
        whole = badge.evaluate(
            "el => el.scrollWidth <= el.clientWidth && el.getBoundingClientRect().right <= window.innerWidth"
        )
        assert whole, '"needs attention" is cut'
        assert overflow(page) == 0, "the jobs list overflows sideways"
        screenshot(page, "jobs-phone")
        for job_id, name in (
            (evaluation["id"], "evaluation"),
            (service.experiment_id, "training"),
            (stuck["id"], "scraping"),
        ):
            page.goto(f"/#/jobs/{job_id}")
            expect(page.get_by_test_id("event-log")).to_be_attached()
            expect(page.get_by_test_id("event-log").locator("li").first).to_be_attached(timeout=RUN_TIMEOUT)
            assert overflow(page) == 0, f"the {name} page overflows sideways at 390 px"
            screenshot(page, f"{name}-phone")
        page.goto("/#/new/scrape")
        assert overflow(page) == 0, "the submit form overflows sideways"
    finally:
        service.api.post(stuck["id"], "abort")
