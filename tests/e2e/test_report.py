"""A finished run's report (issue 16): a page that prints well, and the same as a self-contained
HTML file to download for the lab notebook."""

from __future__ import annotations

import re
from typing import Any

from playwright.sync_api import expect

from tests.e2e.conftest import Service, screenshot
from tests.server.conftest import SMALL_SCRAPE, auth

SECTIONS = ("Outcome", "Parameters", "Powder per region", "Passes", "Forces", "Event log")


def finished_named_run(service: Service) -> dict[str, Any]:
    body = {
        "kind": "scrape",
        "params": SMALL_SCRAPE,
        "name": "report <b>run</b>",
        "sample": "RP-7",
        "notes": "two regions",
    }
    response = service.api.client.post("/api/jobs", json=body, headers=auth("operator"))
    assert response.status_code == 201, response.text
    return service.api.wait(response.json()["id"], "succeeded", timeout=240)


def test_the_report_page_shows_everything_and_prints_without_the_dashboard(page: Any, service: Service) -> None:
    job = finished_named_run(service)
    page.goto(f"/#/jobs/{job['id']}")
    page.get_by_test_id("report-link").click()
    expect(page).to_have_url(re.compile(rf"#/jobs/{job['id']}/report$"))
    report = page.locator("main .report")
    expect(report.get_by_role("heading", level=1)).to_have_text("Scraping run report <b>run</b>")  # escaped, not markup
    for title in SECTIONS:
        expect(report.get_by_role("heading", name=title, exact=True)).to_be_visible()
    expect(report).to_contain_text("RP-7")
    passes = report.locator("#report-passes tbody tr")
    expect(passes).to_have_count(2)  # 2 regions x 1 pass
    expect(passes.first).to_contain_text(re.compile(r"\d+(\.\d)? N"))  # the peak force
    expect(passes.first).to_contain_text("not cut")
    expect(report.locator("#report-forces svg path")).to_have_count(2)
    expect(report.locator("#report-events tbody tr", has_text="olive").first).to_be_visible()  # who
    expect(report.locator("#report-events time").first).to_have_text(re.compile(r"20\d\d.*\d\d:\d\d:\d\d"))  # when

    page.emulate_media(media="print")
    for hidden in ("header.top", "[data-testid=print]", "[data-testid=download-report]"):
        expect(page.locator(hidden)).to_be_hidden()
    expect(page.locator("iframe, .viewer")).to_have_count(0)
    assert page.locator("details:not([open])").count() == 0
    expect(report.get_by_role("heading", name="Event log", exact=True)).to_be_visible()
    screenshot(page, "report-print")


def test_printing_a_run_page_leaves_out_navigation_and_viewer_boxes(page: Any, service: Service) -> None:
    job = finished_named_run(service)
    page.goto(f"/#/jobs/{job['id']}")
    expect(page.get_by_test_id("state")).to_have_text("succeeded")
    page.evaluate("window.dispatchEvent(new Event('beforeprint'))")
    page.emulate_media(media="print")
    expect(page.locator("header.top")).to_be_hidden()
    for viewer in page.locator(".viewer, iframe").all():
        expect(viewer).to_be_hidden()
    assert page.locator("main details:not([open])").count() == 0, "every section is open on paper"


def test_the_report_downloads_as_one_self_contained_file(page: Any, service: Service) -> None:
    job = finished_named_run(service)
    response = service.api.client.get(f"/api/jobs/{job['id']}/report.html")
    assert response.status_code == 200, response.text
    assert response.headers["content-disposition"].startswith("attachment")
    assert "script-src" not in response.headers["content-security-policy"]
    document = response.text
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", document), "the file refers to something outside it"
    assert "<script" not in document and "<link" not in document
    assert "report &lt;b&gt;run&lt;/b&gt;" in document  # what a person wrote is escaped
    for title in SECTIONS:
        assert f">{title}</h2>" in document
    assert "<svg" in document and "<style>" in document

    # Opened from disk, offline, it shows the same report.
    page.set_content(document)
    expect(page.locator("#report-passes tbody tr")).to_have_count(2)
    expect(page.get_by_role("heading", name="Forces")).to_be_visible()
    assert page.locator(".report").evaluate("el => getComputedStyle(el).fontFamily").startswith("system-ui")

    page.goto(f"/#/jobs/{job['id']}/report")
    link = page.get_by_test_id("download-report")
    with page.expect_download() as download:
        link.click()
    assert download.value.suggested_filename == f"scrapelab-report-{job['id']}.html"
