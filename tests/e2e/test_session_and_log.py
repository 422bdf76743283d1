"""Signing in lasts beyond one tab (defect 15), the event log scrolls by keyboard (defect 18a) and
reads in plain words, not code (defect 14)."""

from __future__ import annotations

from typing import Any

from playwright.sync_api import expect

from tests.e2e.conftest import Service, screenshot, sign_in_as
from tests.server.conftest import STUCK_SCRAPE, TOKENS

RUN_TIMEOUT = 180_000  # ms: a worker starts and runs on 2 busy cores


def test_a_job_opened_in_a_new_tab_is_still_signed_in(page: Any, service: Service) -> None:
    page.goto("/#/")
    page.get_by_role("button", name="Sign in").click()
    page.get_by_label("API token").fill(TOKENS["operator"])
    page.get_by_role("dialog").get_by_role("button", name="Sign in").click()
    expect(page.get_by_test_id("who")).to_have_text("olive · operator")

    other = page.context.new_page()  # a new tab of the same browser, as "open in new tab" gives
    other.goto(f"{service.url}/#/new/scrape")
    expect(other.get_by_test_id("who")).to_have_text("olive · operator")
    expect(other.get_by_test_id("submit")).to_be_enabled()

    # Signing out in one tab signs out every tab: none keeps buttons its user may no longer use.
    other.get_by_role("button", name="Sign out").click()
    expect(other.get_by_test_id("who")).to_have_text("Not signed in · viewing only")
    expect(page.get_by_test_id("who")).to_have_text("Not signed in · viewing only")
    page.reload()
    expect(page.get_by_test_id("who")).to_have_text("Not signed in · viewing only")


def test_the_event_log_scrolls_by_keyboard_and_reads_in_plain_words(page: Any, service: Service) -> None:
    job = service.api.submit("scrape", STUCK_SCRAPE)
    service.api.wait(job["id"], "needs_attention", timeout=240)
    service.api.post(job["id"], "abort")  # from a stuck scraper: the scraper stays for the operator
    service.api.wait(job["id"], "aborted", timeout=240)
    sign_in_as(page, "viewer")
    page.set_viewport_size({"width": 1280, "height": 700})
    page.goto(f"/#/jobs/{job['id']}")
    log = page.get_by_test_id("event-log")
    expect(log.locator('.event-kind[data-kind="abort_requested"]')).to_have_text("Abort requested")
    text = log.inner_text()
    for code in ("send reset", "returning_tool", "scraper left for the operator", "resumed: returning"):
        assert code not in text, f"the event log reads like code: {code!r}"
    expect(log).to_contain_text("press Reset")
    expect(log).to_contain_text("resumed: putting the scraper back")
    expect(log).to_contain_text("left in the vial for an operator to free by hand")
    expect(log.locator(".event-kind").first).not_to_contain_text("_")

    scroller = page.get_by_role("region", name="Event log, newest first")
    assert scroller.evaluate("el => el.scrollHeight > el.clientHeight"), "the log should be longer than its box"
    scroller.focus()
    expect(scroller).to_be_focused()
    page.keyboard.press("End")
    page.wait_for_function("el => el.scrollTop > 0", arg=scroller.element_handle())
    before = scroller.evaluate("el => el.scrollTop")
    page.keyboard.press("Home")
    page.wait_for_function("el => el.scrollTop === 0", arg=scroller.element_handle())
    assert before > 0
    screenshot(page, "event-log-plain-words")
