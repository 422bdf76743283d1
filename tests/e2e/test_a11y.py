"""Accessibility (issue 16): axe-core (vendored: tests/e2e/vendor/axe.min.js) finds no serious or
critical violation on any kind of page, and the stuck banner's Reset and Abort are reached and used
with the keyboard alone."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import expect

from tests.e2e.conftest import Service, sign_in_as
from tests.server.conftest import SMALL_SCRAPE, STUCK_SCRAPE

AXE = Path(__file__).parent / "vendor" / "axe.min.js"
RUN_TIMEOUT = 180_000  # ms: a worker starts and runs on 2 busy cores
SERIOUS = {"serious", "critical"}


def axe_violations(page: Any) -> list[str]:
    """Serious and critical violations on the page as it is now (the viewers' frames are not ours)."""
    # evaluate() runs outside the page's CSP, which would refuse an injected <script>.
    page.evaluate(AXE.read_text())
    results = page.evaluate("axe.run(document, {iframes: false, resultTypes: ['violations']})")
    return [
        f"{v['id']} ({v['impact']}): {v['help']} at {[n['target'] for n in v['nodes']][:3]}"
        for v in results["violations"]
        if v["impact"] in SERIOUS
    ]


@pytest.fixture(scope="module")
def jobs(service: Service) -> Iterator[dict[str, str]]:
    """One finished job of each page type, and a stuck scraping run."""
    finished = service.api.submit("scrape", SMALL_SCRAPE)
    evaluation = service.api.submit("evaluate", {"episodes": 1})
    stuck = service.api.submit("scrape", STUCK_SCRAPE)
    service.api.wait(finished["id"], "succeeded", "failed", timeout=240)  # either has a page and a report
    service.api.wait(stuck["id"], "needs_attention", timeout=240)
    service.api.wait(evaluation["id"], "succeeded", "failed", timeout=240)
    other = service.api.submit("scrape", SMALL_SCRAPE)
    service.api.wait(other["id"], "succeeded", "failed", timeout=240)
    yield {"scrape": finished["id"], "evaluate": evaluation["id"], "stuck": stuck["id"], "other": other["id"]}
    service.api.post(stuck["id"], "abort")


def page_urls(jobs: dict[str, str], service: Service) -> dict[str, str]:
    return {
        "jobs list": "/#/",
        "scraping form": "/#/new/scrape",
        "training form": "/#/new/train",
        "evaluation form": "/#/new/evaluate",
        "scraping run": f"/#/jobs/{jobs['scrape']}",
        "stuck scraping run": f"/#/jobs/{jobs['stuck']}",
        "training": f"/#/jobs/{service.experiment_id}",
        "evaluation": f"/#/jobs/{jobs['evaluate']}",
        "report": f"/#/jobs/{jobs['scrape']}/report",
        "compare": f"/#/compare?ids={jobs['scrape']},{jobs['other']}",
    }


def test_no_serious_accessibility_violation_on_any_page(page: Any, service: Service, jobs: dict[str, str]) -> None:
    sign_in_as(page, "operator")
    found = {}
    for name, url in page_urls(jobs, service).items():
        page.goto(url)
        expect(page.locator("main .page > *").first).to_be_visible()
        if "/jobs/" in url and not url.endswith("/report"):
            expect(page.get_by_test_id("event-log").locator("li").first).to_be_attached(timeout=RUN_TIMEOUT)
        if name.endswith("form"):
            # Its error messages too: one number out of range, so that the form is refused (its
            # defaults would submit a real job, a 50,000-step training that would run all session).
            page.locator("form.job-form input[type=number]").first.fill("-1")
            page.get_by_test_id("submit").click()
            expect(page.locator("form.job-form .field-error").filter(has_text=re.compile(r"\S")).first).to_be_visible()
            assert page.url.endswith(url.lstrip("/")), f"the {name} submitted a job: {page.url}"
            page.keyboard.press("Escape")
        problems = axe_violations(page)
        if problems:
            found[name] = problems
    assert not found, f"axe-core: {found}"


def test_the_stuck_banner_works_by_keyboard_alone(page: Any, service: Service) -> None:
    job = service.api.submit("scrape", STUCK_SCRAPE)
    try:
        sign_in_as(page, "operator")
        page.goto(f"/#/jobs/{job['id']}")
        banner = page.get_by_test_id("stuck-banner")
        expect(banner).to_be_visible(timeout=RUN_TIMEOUT)
        page.wait_for_timeout(1500)  # long enough for an embedded viewer to grab focus, as in defect 1

        def tab_to(target: Any, key: str = "Tab", limit: int = 80) -> None:
            for _ in range(limit):
                page.keyboard.press(key)
                if target.evaluate("el => el === document.activeElement"):
                    return
            raise AssertionError(f"{key} never reached {target}")

        reset = banner.get_by_test_id("reset")
        abort = banner.get_by_test_id("abort")
        tab_to(reset)
        tab_to(abort)
        tab_to(reset, "Shift+Tab")  # and back
        page.keyboard.press("Enter")
        dialog = page.locator("#dialog")
        expect(dialog).to_be_visible()
        expect(dialog.get_by_role("button", name="Cancel")).to_be_focused()
        page.keyboard.press("Escape")
        expect(dialog).to_be_hidden()
        expect(reset).to_be_focused()  # focus comes back to the button that opened it

        tab_to(abort)
        page.keyboard.press("Enter")
        expect(dialog.get_by_role("button", name="Cancel")).to_be_focused()
        page.keyboard.press("Tab")
        expect(dialog.get_by_test_id("confirm")).to_be_focused()
        page.keyboard.press("Enter")
        expect(page.get_by_test_id("state")).to_have_text("aborted", timeout=RUN_TIMEOUT)
    finally:
        service.api.post(job["id"], "abort")
