"""The run pages as a chemist reads them: labelled durations (defect 5), the |Fz| limit on Fz only
and what is safe for glass (7), readings that do not grey out while a run waits or between
evaluations (8), "waiting for the first data" rather than "no data" (9), the powder map under its
region labels (11), viewers and the recording on evaluation pages (6), the per-pass table, the
colour bar, the ETA, and charts that read out and zoom."""

from __future__ import annotations

import json
import re
from typing import Any

import pytest
from playwright.sync_api import expect

from tests.e2e.conftest import Service
from tests.server.conftest import SMALL_SCRAPE, STUCK_SCRAPE

RUN_TIMEOUT = 240_000  # ms: a worker starts and runs a small scrape on a shared 2-core machine
WAIT_S = 300.0
ONE_REGION_OF_FOUR: dict[str, Any] = {"policy": "scripted", "regions": 4, "passes": 1, "only_regions": [1]}


@pytest.fixture(scope="module")
def finished(service: Service) -> dict[str, Any]:
    return service.api.wait(service.api.submit("scrape", SMALL_SCRAPE)["id"], "succeeded", timeout=WAIT_S)


def contrast(page: Any, selector: str) -> float:
    """The WCAG contrast of an element's text against white."""
    return page.evaluate(  # type: ignore[no-any-return]
        """(selector) => {
          const [r, g, b] = getComputedStyle(document.querySelector(selector)).color.match(/\\d+/g).map(Number);
          const lum = (c) => { c /= 255; return c <= 0.03928 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4; };
          const l = 0.2126 * lum(r) + 0.7152 * lum(g) + 0.0722 * lum(b);
          return 1.05 / (l + 0.05);
        }""",
        selector,
    )


def test_a_finished_run_labels_its_two_clocks_and_lists_its_passes(page: Any, finished: dict[str, Any]) -> None:
    page.goto(f"/#/jobs/{finished['id']}")
    result = page.get_by_test_id("result")
    expect(result).to_contain_text("Run time (wall clock)")
    expect(result).to_contain_text("Simulated time")
    one_format = re.compile(r"^\d+ s$|^\d+ min \d\d s$")
    expect(page.get_by_test_id("result-wall-time")).to_have_text(one_format)
    expect(page.get_by_test_id("result-sim-time")).to_have_text(one_format)
    expect(result).not_to_contain_text("s simulated")

    rows = page.get_by_test_id("passes-table").locator("tbody tr")
    expect(rows).to_have_count(finished["result"]["passes_done"])
    expect(rows.first.locator("td").nth(0)).to_have_text("1")  # regions from 1, as everywhere on the page
    expect(rows.first.locator("td").nth(2)).to_have_text(re.compile(r"^\d+\.\d N$"))
    expect(rows.first.locator("td").nth(4)).to_have_text(re.compile("reached the bottom|cut by|stopped before"))
    expect(page.get_by_test_id("eta")).to_have_text("none: done")


def per_region_column(page: Any) -> list[float]:
    """The "Powder removed" column of the result's "Per region" table, in per cent."""
    result = page.get_by_test_id("result")
    result.locator("summary", has_text="Per region").click()
    cells = result.locator("details table tbody tr td:nth-child(4)")
    expect(cells.first).to_have_text(re.compile(r"^\d+\.\d %$"))
    return [float(text.rstrip(" %")) for text in cells.all_inner_texts()]


def recovered(page: Any) -> float:
    text = page.get_by_test_id("result-powder").inner_text()
    assert re.fullmatch(r"\d+\.\d %", text), text
    return float(text.rstrip(" %"))


def test_the_powder_per_region_adds_up_to_the_powder_recovered(
    page: Any, service: Service, finished: dict[str, Any]
) -> None:
    """Defect 4: the column summed to 20.5 % on a run that recovered 100 % (the sweeps outside a
    pass went uncounted); on a finished run and on an aborted one it now adds up."""
    page.goto(f"/#/jobs/{finished['id']}")
    column = per_region_column(page)
    assert len(column) == SMALL_SCRAPE["regions"]
    assert sum(column) == pytest.approx(recovered(page), abs=0.05 * len(column) + 0.05)

    stuck = service.api.submit("scrape", {**SMALL_SCRAPE, "faults": [{"region": 1, "pass": 0}]})
    service.api.wait(stuck["id"], "needs_attention", timeout=WAIT_S)
    assert service.api.post(stuck["id"], "abort").status_code == 200
    aborted = service.api.wait(stuck["id"], "aborted", timeout=WAIT_S)
    if not (aborted["result"] or {}).get("per_region"):
        pytest.fail(f"an aborted run keeps its per-region powder: {aborted['result']}")
    page.goto(f"/#/jobs/{aborted['id']}")
    column = per_region_column(page)
    assert sum(column) == pytest.approx(recovered(page), abs=0.05 * len(column) + 0.05)
    assert recovered(page) > 0  # region 1 was scraped before the jam in region 2


def test_the_force_limit_is_drawn_on_fz_only_with_a_note_for_glass(page: Any, finished: dict[str, Any]) -> None:
    page.goto(f"/#/jobs/{finished['id']}")
    fz = page.get_by_test_id("fz-chart")
    drag = page.get_by_test_id("drag-chart")
    expect(fz.locator('polyline[data-series="Fz"]')).to_be_attached()
    expect(fz.locator("line.limit")).to_have_count(2)  # +limit and -limit
    expect(drag.locator('polyline[data-series="Fx"]')).to_be_attached()
    expect(drag.locator("line.limit")).to_have_count(0)  # no |F| limit set: Fx and Fy are not limited
    expect(drag.locator('polyline[data-series="Fz"]')).to_have_count(0)
    expect(page.get_by_test_id("glass-note")).to_contain_text("glass")
    expect(page.get_by_test_id("glass-note")).to_contain_text("20 N")


def test_charts_read_out_under_the_pointer_and_zoom(page: Any, finished: dict[str, Any]) -> None:
    page.goto(f"/#/jobs/{finished['id']}")
    chart = page.get_by_test_id("fz-chart").get_by_test_id("chart")
    expect(chart.locator('polyline[data-series="Fz"]')).to_be_attached()
    chart.scroll_into_view_if_needed()
    box = chart.bounding_box()
    page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.5)
    readout = page.get_by_test_id("fz-chart").get_by_test_id("chart-readout")
    expect(readout).to_have_text(re.compile(r"^t \d+\.\d+ s: Fz -?\d+\.\d+ N$"))

    before = len(chart.locator('polyline[data-series="Fz"]').get_attribute("points").split())
    page.mouse.move(box["x"] + box["width"] * 0.3, box["y"] + box["height"] * 0.5)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.6, box["y"] + box["height"] * 0.5, steps=5)
    page.mouse.up()
    reset = page.get_by_test_id("fz-chart").get_by_test_id("reset-zoom")
    expect(reset).to_be_visible()
    after = len(chart.locator('polyline[data-series="Fz"]').get_attribute("points").split())
    assert after < before, f"zooming in kept {after} of {before} points"
    reset.click()
    expect(reset).to_be_hidden()
    assert len(chart.locator('polyline[data-series="Fz"]').get_attribute("points").split()) == before


def test_the_powder_map_lines_up_with_its_region_labels(page: Any, service: Service) -> None:
    job = service.api.wait(service.api.submit("scrape", ONE_REGION_OF_FOUR)["id"], "succeeded", timeout=WAIT_S)
    page.goto(f"/#/jobs/{job['id']}")
    powder = page.get_by_test_id("powder-map")
    expect(powder.locator("rect").first).to_be_attached()
    expect(page.get_by_test_id("colour-bar")).to_be_attached()
    geometry = powder.evaluate(
        """(box) => {
          const svg = box.querySelector("svg");
          const lines = [...svg.querySelectorAll("line.region-line")].map((l) => Number(l.getAttribute("x1")));
          const label = [...svg.querySelectorAll("text.region-label")].find((t) => t.textContent === "R2");
          const cells = [...svg.querySelectorAll("rect")].filter((r) => r.querySelector("title"));
          const cleaned = cells.filter(
            (r) => /: ([0-4]?\\d) % left/.test(r.querySelector("title").textContent),
          );
          const spans = cleaned.map((r) => [Number(r.getAttribute("x")), Number(r.getAttribute("width"))]);
          return { lines, label: Number(label.getAttribute("x")), cleaned: spans };
        }"""
    )
    edges = sorted({*geometry["lines"], 630.0})  # the map's right edge closes the last region
    left = max(x for x in edges if x < geometry["label"])
    right = min(x for x in edges if x > geometry["label"])
    assert geometry["cleaned"], "the run cleaned nothing?"
    outside = [x for x, w in geometry["cleaned"] if x < left - 0.5 or x + w > right + 1.0]
    assert not outside, f"cleaned cells outside R2 ({left}..{right}): {outside}"


def test_a_waiting_run_s_readings_do_not_grey_out(page: Any, service: Service) -> None:
    job = service.api.submit("scrape", STUCK_SCRAPE)
    try:
        page.goto(f"/#/jobs/{job['id']}")
        expect(page.get_by_test_id("stuck-banner")).to_be_visible(timeout=RUN_TIMEOUT)
        region = page.locator(".live").filter(has=page.get_by_test_id("region"))
        # The run holds still: its last reading grows old (past the 5 s that greys a reading)...
        expect(region.locator(".age")).to_have_text(re.compile(r"^([6-9]|\d\d) s ago$|min ago"), timeout=60_000)
        # ...and is still what the run is, not stale.
        expect(region).not_to_have_class(re.compile("stale"))
        expect(page.locator(".live.stale")).to_have_count(0)
    finally:
        service.api.post(job["id"], "abort")
    # Any greyed text still reads: 4.5:1 or more on white.
    page.evaluate(
        "() => document.body.append(Object.assign(document.createElement('span'), {className: 'live stale', innerHTML: '<span class=value id=probe>x</span>'}))"  # noqa: E501
    )
    assert contrast(page, "#probe") >= 4.5


def test_training_curves_are_not_stale_between_evaluations(page: Any, service: Service) -> None:
    job = service.api.submit(
        "train",
        # A first evaluation soon, the next ones further apart than the "updated" age checked below.
        {"algo": "sac", "preset": "cpu", "steps": 200_000, "seeds": [0], "eval": {"every": 600, "episodes": 1}},
    )
    try:
        page.goto(f"/#/jobs/{job['id']}")
        curves = page.get_by_test_id("curves")
        expect(curves.locator("polyline.series, circle").first).to_be_attached(timeout=RUN_TIMEOUT)
        updated = curves.locator(".live").first
        expect(updated.locator(".age")).to_have_text(re.compile(r"^([6-9]|\d\d) s ago$|min ago"), timeout=120_000)
        expect(page.get_by_test_id("state")).to_have_text("running")
        expect(updated).not_to_have_class(re.compile("stale"))
    finally:
        service.api.post(job["id"], "abort")


# The page's stream, played by the test: the service's record and the run's first message, then
# nothing (a worker still building its simulation), with the page's clock run on.
FAKE_EVENT_SOURCE = """
if (window === window.top) {
  window.__sources = [];
  window.EventSource = class {
    constructor(url) { this.url = url; this.readyState = 0; this.listeners = {}; window.__sources.push(this); }
    addEventListener(name, fn) { (this.listeners[name] ||= []).push(fn); }
    close() { this.readyState = 2; }
    emit(name, data) { for (const fn of this.listeners[name] || []) fn({ data: JSON.stringify(data) }); }
    open() { this.readyState = 1; this.onopen?.(); }
  };
  window.EventSource.CLOSED = 2;
}
"""


def test_a_run_that_just_started_waits_for_its_first_data(page: Any, service: Service) -> None:
    job = service.api.submit("scrape", STUCK_SCRAPE)  # its record only: the test plays its stream
    service.api.post(job["id"], "abort")
    running = {**job, "state": "running", "progress": {}, "result": None, "finished_at": None, "exit_reason": None}
    page.route(
        f"**/api/jobs/{job['id']}",
        lambda route: route.fulfill(status=200, content_type="application/json", body=json.dumps(running)),
    )
    page.route(f"**/api/jobs/{job['id']}/files/messages.jsonl", lambda route: route.fulfill(status=404, body=""))
    page.add_init_script(FAKE_EVENT_SOURCE)
    page.clock.install()
    page.goto(f"/#/jobs/{job['id']}")
    page.wait_for_function("() => window.__sources.length > 0")
    page.evaluate(
        """(job) => { const s = window.__sources[0]; s.open(); s.emit("job", { job });
           s.emit("state", { type: "state", v: 1, t: Date.now() / 1000, state: "homing", reason: "" }); }""",
        running,
    )
    expect(page.get_by_test_id("state")).to_have_text("running")
    page.clock.run_for(30_000)  # no reading for 30 s: the worker still builds its simulation
    status = page.get_by_test_id("stream-status")
    expect(status).to_contain_text("waiting for the first data")
    expect(status).not_to_contain_text("no data")
    expect(page.get_by_test_id("fz-chart").get_by_test_id("chart-empty")).to_have_text("Waiting for the first data…")


def test_an_evaluation_shows_its_viewer_and_recording(page: Any, service: Service) -> None:
    job = service.api.wait(service.api.submit("evaluate", {"episodes": 1})["id"], "succeeded", timeout=WAIT_S)
    if not job["viewers"]["recording"]:
        pytest.skip("the service recorded no recording for this evaluation: nothing for the page to link")
    page.goto(f"/#/jobs/{job['id']}")
    viewers = page.get_by_test_id("viewers")
    expect(viewers.get_by_test_id("recording")).to_have_attribute("href", job["viewers"]["recording"])
    if job["viewers"]["rerun"]:
        expect(viewers.get_by_test_id("open-rerun")).to_have_attribute("href", job["viewers"]["rerun"])
        expect(viewers.locator("iframe")).to_have_count(0)  # on demand only
        viewers.get_by_test_id("show-viewers").click()
        expect(viewers.get_by_test_id("iframe-rerun")).to_have_attribute("src", job["viewers"]["rerun"])


def test_a_training_page_shows_its_recording(page: Any, service: Service) -> None:
    job = service.api.wait(service.experiment_id, "succeeded", timeout=WAIT_S)
    page.goto(f"/#/jobs/{job['id']}")
    viewers = page.get_by_test_id("viewers")
    expect(viewers).to_be_visible()
    if job["viewers"]["recording"]:
        expect(viewers.get_by_test_id("recording")).to_have_attribute("href", job["viewers"]["recording"])
    if job["viewers"]["rerun"]:
        expect(viewers.get_by_test_id("open-rerun")).to_have_attribute("href", job["viewers"]["rerun"])
