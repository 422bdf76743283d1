"""A run that needs a person alerts the page it is shown on: a sound (WebAudio, generated), a
browser notification where the person allowed them, and the tab's title, which goes back once the
run resumes. The browser is asked for permission from a button only, never on load."""

from __future__ import annotations

import re
from typing import Any

from playwright.sync_api import expect

from tests.e2e.conftest import Service, sign_in_as
from tests.server.conftest import SMALL_SCRAPE

RUN_TIMEOUT = 240_000  # ms: a shared 2-core machine
# Stuck in the second region: the page is open (and has seen the run run) before the run waits.
LATE_STUCK_SCRAPE: dict[str, Any] = {**SMALL_SCRAPE, "faults": [{"region": 1, "pass": 0}]}

# What the page asks of the browser, recorded: each Notification made, each permission request,
# each tone started (the page's own WebAudio graph still plays).
RECORD_ALERTS = """
if (window === window.top) {
  window.__alerts = { notes: [], asked: 0, tones: 0 };
  const Real = window.Notification;
  class Recorded extends Real {
    constructor(title, options) {
      window.__alerts.notes.push({ title, body: (options || {}).body || "" });
      super(title, options);
    }
    static get permission() { return Real.permission; }
    static requestPermission(...args) { window.__alerts.asked += 1; return Real.requestPermission(...args); }
  }
  window.Notification = Recorded;
  const RealAudio = window.AudioContext;
  window.AudioContext = class extends RealAudio {
    createOscillator() { window.__alerts.tones += 1; return super.createOscillator(); }
  };
}
"""


def alerts(page: Any) -> dict[str, Any]:
    return page.evaluate("() => window.__alerts")  # type: ignore[no-any-return]


def test_a_stuck_run_alerts_by_title_sound_and_notification_then_clears(page: Any, service: Service) -> None:
    page.context.grant_permissions(["notifications"])
    page.add_init_script(RECORD_ALERTS)
    sign_in_as(page, "operator")
    job = service.api.submit("scrape", LATE_STUCK_SCRAPE)
    try:
        page.goto(f"/#/jobs/{job['id']}")
        expect(page.get_by_test_id("alerts-status")).to_contain_text("You will be notified")
        expect(page.get_by_test_id("enable-notifications")).to_be_hidden()  # granted already: nothing to ask
        expect(page).not_to_have_title(re.compile("Needs attention"))

        expect(page.get_by_test_id("stuck-banner")).to_be_visible(timeout=RUN_TIMEOUT)
        expect(page).to_have_title(re.compile(r"^⚠ Needs attention — "))
        page.wait_for_function("() => window.__alerts.notes.length > 0")
        seen = alerts(page)
        assert len(seen["notes"]) == 1, seen["notes"]
        assert "Needs attention" in seen["notes"][0]["title"] and job["id"] in seen["notes"][0]["title"]
        assert "stuck" in seen["notes"][0]["body"], seen["notes"][0]
        assert seen["tones"] >= 1, "no sound was played"
        assert seen["asked"] == 0, "the page asked for permission by itself"

        service.api.post(job["id"], "reset")
        expect(page.get_by_test_id("state")).to_have_text(re.compile("running|succeeded"), timeout=RUN_TIMEOUT)
        expect(page).not_to_have_title(re.compile("Needs attention"))
        assert len(alerts(page)["notes"]) == 1, "the resumed run alerted again"
    finally:
        service.api.post(job["id"], "abort")


def test_notifications_are_asked_for_from_a_button_only(page: Any, service: Service) -> None:
    page.add_init_script(RECORD_ALERTS)
    job = service.api.wait(service.api.submit("scrape", SMALL_SCRAPE)["id"], "succeeded", timeout=300)
    page.goto(f"/#/jobs/{job['id']}")
    ask = page.get_by_test_id("enable-notifications")
    expect(ask).to_be_visible()
    expect(page.get_by_test_id("state")).to_have_text("succeeded")
    assert alerts(page)["asked"] == 0, "the page asked for permission on load"
    page.context.grant_permissions(["notifications"])  # what the person answers
    ask.click()
    expect(page.get_by_test_id("alerts-status")).to_contain_text("You will be notified")
    assert alerts(page)["asked"] == 1
    assert alerts(page)["notes"] == [], "a finished run alerts nobody"
