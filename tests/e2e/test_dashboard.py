"""What a chemist does in the dashboard: start a run, deal with a stuck scraper, abort a training
job, look at a finished run, and what a viewer may not do. Every assertion is on what the page shows."""

from __future__ import annotations

import re
import time
from typing import Any

import httpx
from playwright.sync_api import expect

from tests.e2e.conftest import Service, screenshot, sign_in_as
from tests.server.conftest import SMALL_SCRAPE, STUCK_SCRAPE, TOKENS
from workflows.policies import DEFAULT_POLICY_NAME, SHIPPED_POLICIES

RUN_TIMEOUT = 90_000  # ms: a worker starts (imports pybullet, torch) and runs a 2-region scrape


def test_stuck_run_from_the_form_then_reset_and_finish(page: Any, service: Service) -> None:
    page.goto("/#/new/scrape")
    page.get_by_role("button", name="Sign in").click()
    page.get_by_label("API token").fill(TOKENS["operator"])
    page.get_by_role("dialog").get_by_role("button", name="Sign in").click()
    expect(page.get_by_test_id("who")).to_have_text("olive · operator")

    page.get_by_label("Policy").select_option("scripted")
    page.get_by_label("Regions around the wall").fill("2")
    page.get_by_label("Passes per region").fill("1")
    page.get_by_role("button", name="Add a stuck scraper").click()
    expect(page.get_by_label("Region", exact=True)).to_have_value("1")  # counted from 1, as on the run's page
    screenshot(page, "submit-scrape")
    page.get_by_test_id("submit").click()

    banner = page.get_by_test_id("stuck-banner")
    expect(banner).to_be_visible(timeout=RUN_TIMEOUT)
    expect(banner).to_contain_text("The scraper is stuck")
    expect(page.get_by_test_id("run-reason")).to_contain_text("Free the scraper by hand")
    expect(page.get_by_test_id("state")).to_have_text("needs attention")
    expect(page.get_by_test_id("region")).to_have_text("1 of 2")
    expect(page.locator(".live").filter(has=page.get_by_test_id("region")).locator(".age")).to_have_text(
        re.compile(r"now|\d+ s ago")
    )
    screenshot(page, "scrape-stuck")

    banner.get_by_test_id("reset").click()
    dialog = page.locator("#dialog")
    expect(dialog).to_be_visible()
    expect(dialog.get_by_role("button", name="Cancel")).to_be_focused()  # the safe choice first
    dialog.get_by_test_id("confirm").click()

    expect(page.get_by_test_id("state")).to_have_text("succeeded", timeout=RUN_TIMEOUT)
    expect(banner).to_be_hidden()
    powder = page.get_by_test_id("result-powder")
    expect(powder).to_have_text(re.compile(r"\d+\.\d %"))
    assert float(powder.inner_text().split()[0]) > 0, "a finished run recovered some powder"
    log = page.get_by_test_id("event-log")
    expect(log.locator("li", has_text="reset requested")).to_contain_text("olive")
    expect(page.get_by_test_id("stream-status")).to_contain_text("job ended")
    screenshot(page, "scrape-finished")


def test_viewer_sees_the_stuck_run_but_cannot_reset(page: Any, service: Service) -> None:
    job = service.api.submit("scrape", STUCK_SCRAPE)
    try:
        page.goto(f"/#/jobs/{job['id']}")  # not signed in: reads are public
        banner = page.get_by_test_id("stuck-banner")
        expect(banner).to_be_visible(timeout=RUN_TIMEOUT)
        expect(banner.get_by_test_id("reset")).to_be_disabled()
        expect(banner.get_by_test_id("abort")).to_be_disabled()
        expect(page.get_by_test_id("actions-note")).to_contain_text("sign in with an operator token")

        sign_in_as(page, "viewer")
        page.reload()
        expect(page.get_by_test_id("who")).to_have_text("vera · viewer")
        expect(banner).to_be_visible()
        expect(banner.get_by_test_id("reset")).to_be_disabled()
        page.set_viewport_size({"width": 820, "height": 1180})  # a tablet beside the robot
        expect(banner).to_be_visible()
        screenshot(page, "scrape-stuck-viewer-tablet")
    finally:
        service.api.post(job["id"], "abort")
    expect(page.get_by_test_id("state")).to_have_text("aborted", timeout=RUN_TIMEOUT)  # live, no reload


def test_a_lost_stream_is_shown_as_lost(page: Any, service: Service) -> None:
    job = service.api.submit("scrape", STUCK_SCRAPE)
    try:
        page.route("**/stream*", lambda route: route.abort())  # the network drops every stream
        page.goto(f"/#/jobs/{job['id']}")
        expect(page.get_by_test_id("stream-status")).to_contain_text("connection lost")
    finally:
        service.api.post(job["id"], "abort")


def test_abort_a_training_job(page: Any, service: Service) -> None:
    sign_in_as(page, "operator")
    page.goto("/#/new/train")
    expect(page.get_by_label("Preset")).to_have_value("cpu")
    page.get_by_label("Steps per seed").fill("1000000")
    page.get_by_test_id("submit").click()

    expect(page.get_by_test_id("steps")).to_contain_text("of 1,000,000", timeout=RUN_TIMEOUT)
    expect(page.get_by_test_id("steps-per-s")).to_contain_text("steps/s")
    expect(page.get_by_test_id("state")).to_have_text("running")
    screenshot(page, "training-running")

    page.get_by_test_id("abort").click()
    page.locator("#dialog").get_by_test_id("confirm").click()
    expect(page.get_by_test_id("state")).to_have_text("aborted", timeout=RUN_TIMEOUT)
    log = page.get_by_test_id("event-log")
    expect(log.locator("li", has_text="abort requested by olive")).to_be_visible()
    expect(log.locator("li", has_text="aborted by olive (stopped: stop requested)")).to_be_visible()  # the end says who
    expect(page.get_by_test_id("abort")).to_be_hidden()
    screenshot(page, "training-aborted")


def test_a_finished_run_replays(page: Any, service: Service) -> None:
    job = service.api.submit("scrape", SMALL_SCRAPE)
    job = service.api.wait(job["id"], "succeeded")
    page.goto(f"/#/jobs/{job['id']}")
    expect(page.get_by_test_id("state")).to_have_text("succeeded")
    # The traces and the powder map come back from the run's records, not only from a live stream.
    expect(page.locator('polyline[data-series="Fz"]')).to_have_attribute("points", re.compile(r"\S+ \S+ \S+"))
    expect(page.get_by_test_id("powder-map").locator("svg rect").first).to_be_attached()

    viewers = page.get_by_test_id("viewers")
    provided = job["viewers"]
    expect(viewers.locator("iframe")).to_have_count(0)  # the viewers load when asked
    viewers.get_by_test_id("show-viewers").click()
    assert "recording.rrd" in provided["rerun"] and provided["viser"].endswith(f"/api/jobs/{job['id']}/viser")
    # Not signed in: the recording plays in the Rerun viewer, and the 3D replay (a process of the
    # service's) asks for a sign-in instead of a frame that would only show a refusal.
    expect(viewers.get_by_test_id("iframe-rerun")).to_have_attribute("src", provided["rerun"])
    expect(viewers.get_by_test_id("iframe-viser")).to_have_count(0)
    expect(viewers.get_by_test_id("replay-needs-sign-in")).to_contain_text("Sign in to replay this run in 3D")
    assert httpx.get(provided["viser"], follow_redirects=False, timeout=60).status_code == 401
    replay_log = service.api.settings.jobs_dir.resolve() / job["id"] / "replay.log"
    assert not replay_log.exists()  # nothing started for an anonymous reader
    viewers.get_by_test_id("replay-needs-sign-in").get_by_role("button", name="Sign in").click()
    dialog = page.get_by_role("dialog")
    dialog.get_by_label("API token").fill(TOKENS["viewer"])
    dialog.get_by_role("button", name="Sign in").click()
    expect(viewers.get_by_test_id("replay-needs-sign-in")).to_have_count(0)
    for name in ("viser", "rerun"):
        expect(viewers.get_by_test_id(f"iframe-{name}")).to_have_attribute("src", provided[name])
        expect(viewers.get_by_test_id(f"open-{name}")).to_have_attribute("href", provided[name])
        expect(viewers.get_by_test_id(f"open-{name}")).to_have_attribute("target", "_blank")
    # The replay was started by the signed-in page's own frame (its request carries the session).
    deadline = time.monotonic() + 120
    while not replay_log.exists():
        assert time.monotonic() < deadline, "the signed-in page's frame started no replay"
        time.sleep(0.2)
    for name in ("viser", "rerun"):  # what the frames show answers
        assert httpx.get(provided[name], follow_redirects=True, timeout=60).status_code == 200, name
    expect(viewers.get_by_test_id("recording")).to_have_attribute("href", provided["recording"])
    files = page.get_by_role("region", name="Files")
    expect(files.get_by_role("link", name="summary.json")).to_be_visible()
    screenshot(page, "scrape-replay")


def test_refused_parameters_are_shown_next_to_their_field(page: Any, service: Service) -> None:
    sign_in_as(page, "operator")
    page.goto("/#/new/scrape")
    page.get_by_label("Regions around the wall").fill("0")
    page.get_by_test_id("submit").click()
    error = page.locator('[data-field="regions"] .field-error')
    expect(error).to_contain_text("must be at least 1")
    expect(page.get_by_label("Regions around the wall")).to_be_focused()
    assert "#/new/scrape" in page.url, "nothing was submitted"

    # A problem across fields (a fault outside the run) goes to the field it concerns (issue 16).
    page.get_by_label("Regions around the wall").fill("2")
    page.get_by_role("button", name="Add a stuck scraper").click()
    page.get_by_label("Region", exact=True).fill("5")
    page.get_by_test_id("submit").click()
    expect(page.locator('[data-field="faults.0.region"] .field-error')).to_contain_text("There is no region 5")
    expect(page.get_by_test_id("form-error")).to_be_empty()
    expect(error).to_be_empty()
    screenshot(page, "submit-422")


def test_jobs_list_updates_live_and_filters(page: Any, service: Service) -> None:
    page.goto("/#/")
    expect(page.get_by_test_id("stream-status")).to_contain_text("live")
    page.evaluate("window.notReloaded = true")
    job = service.api.submit("scrape", STUCK_SCRAPE)
    try:
        row = page.locator(f'tr[data-job="{job["id"]}"]')
        expect(row).to_contain_text("olive")
        expect(row.get_by_test_id("state")).to_have_text("needs attention", timeout=RUN_TIMEOUT)
        expect(row).to_contain_text("region 1 of 2, pass 1 of 1")
        assert page.evaluate("window.notReloaded"), "the list updated without a reload"
        screenshot(page, "jobs")

        page.get_by_label("Kind").select_option("train")
        expect(row).to_be_hidden()
        expect(page.locator("tr[data-job]").first.locator('td[data-label="Kind"]')).to_have_text("training")
        page.get_by_label("Kind").select_option("")
        page.get_by_label("State").select_option("needs_attention")
        expect(page.locator(f'tr[data-job="{job["id"]}"]')).to_be_visible()
        states = page.locator("tr[data-job]").get_by_test_id("state").all_inner_texts()
        assert set(states) == {"needs attention"}, states
    finally:
        service.api.post(job["id"], "abort")
    # A job that leaves the filtered state leaves the filtered list.
    expect(page.locator(f'tr[data-job="{job["id"]}"]')).to_be_hidden(timeout=RUN_TIMEOUT)


def test_training_page_shows_curves_per_seed_and_mean(page: Any, service: Service) -> None:
    job = service.api.wait(service.experiment_id, "succeeded", timeout=150)
    page.goto(f"/#/jobs/{job['id']}")
    curves = page.get_by_test_id("curves")
    for name in ("seed 0", "seed 1", "mean ± s.e."):
        expect(curves.locator(f'polyline[data-series="{name}"]')).to_have_count(2)  # success and return
    expect(curves.locator("polygon.band")).to_have_count(2)
    # Success counts force; beside it, on the success chart only, the paper's criterion.
    expect(curves.locator('polyline[data-series="mean goal reached, force not counted"]')).to_have_count(1)
    expect(curves).to_contain_text("Success within the force limits")
    expect(page.get_by_test_id("curriculum")).to_contain_text("main")
    models = page.get_by_role("region", name="Saved models")
    expect(models.get_by_role("link", name="seed_0/policy.zip")).to_be_visible()
    screenshot(page, "training-finished")


def test_an_evaluation_from_the_form(page: Any, service: Service) -> None:
    sign_in_as(page, "operator")
    page.goto("/#/new/evaluate")
    expect(page.get_by_label("Policy")).to_have_value("default")
    # Every shipped policy by name (the older ones stay, for comparison), the default's named.
    options = page.get_by_label("Policy").locator("option")
    names = [option.get_attribute("value") for option in options.all()]
    assert names[: len(SHIPPED_POLICIES) + 1] == ["default", *SHIPPED_POLICIES]
    expect(options.first).to_have_text(re.compile(rf"^default · {DEFAULT_POLICY_NAME}: "))
    page.get_by_label("Episodes").fill("2")
    screenshot(page, "submit-evaluate")
    page.get_by_test_id("submit").click()
    expect(page.get_by_test_id("state")).to_have_text("succeeded", timeout=RUN_TIMEOUT)
    expect(page.get_by_test_id("success-rate")).to_have_text(re.compile(r"\d+ %"))
    expect(page.get_by_test_id("goal-rate")).to_have_text(re.compile(r"\d+ %"))  # the paper's, beside it
    expect(page.get_by_test_id("over-limit")).to_contain_text("of episodes, peak")
    expect(page.get_by_role("cell", name="10001")).to_be_visible()  # the second episode's seed
    screenshot(page, "evaluation")


def test_the_papers_curriculum_is_offered_and_editable(page: Any, service: Service) -> None:
    page.goto("/#/new/train")
    page.get_by_label("Steps per seed").fill("16000")
    page.get_by_label("The paper's two stages").check()
    expect(page.get_by_test_id("curriculum")).to_contain_text("top_of_vial")
    expect(page.get_by_test_id("curriculum")).to_contain_text("8000 steps or until 90 % evaluation success")
    page.get_by_label("Custom stages").check()
    stages = page.get_by_test_id("stages")
    expect(stages.locator("fieldset.stage")).to_have_count(2)
    expect(stages.locator("fieldset.stage").nth(1).get_by_label("Name")).to_have_value("outside")
    expect(page.get_by_test_id("submit")).to_be_disabled()  # not signed in: viewing only
    screenshot(page, "submit-train-curriculum")
