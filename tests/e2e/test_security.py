"""The security review's findings in the browser (issue 12, items 4 and 8): the dashboard's live
streams work with no token in any URL, even where reads need signing in, and no other site can
frame the dashboard."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from server.telemetry import free_port
from tests.e2e.conftest import dashboard_tab
from tests.server.conftest import STUCK_SCRAPE, TOKENS, auth, make_settings, serving

RUN_TIMEOUT = 90_000  # ms


@pytest.fixture(scope="module")
def closed_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A service whose reads need a token: a stream that works was signed in by the cookie."""
    settings = make_settings(tmp_path_factory.mktemp("e2e-closed") / "data", public_read=False, port=free_port())
    with serving(settings) as url:
        yield url


@pytest.fixture
def closed_page(browser: Any, closed_url: str) -> Iterator[Any]:
    yield from dashboard_tab(browser, closed_url)


def test_live_streams_work_without_a_token_in_any_url(closed_page: Any, closed_url: str) -> None:
    page = closed_page
    urls: list[str] = []
    page.on("request", lambda request: urls.append(request.url))
    job = httpx.post(
        f"{closed_url}/api/jobs", json={"kind": "scrape", "params": STUCK_SCRAPE}, headers=auth("operator"), timeout=30
    ).json()
    try:
        page.goto("/#/")
        page.get_by_role("button", name="Sign in").click()  # the dialog, as a chemist signs in
        page.get_by_label("API token").fill(TOKENS["viewer"])
        page.get_by_role("dialog").get_by_role("button", name="Sign in").click()
        expect(page.get_by_test_id("who")).to_have_text("vera · viewer")

        page.goto(f"/#/jobs/{job['id']}")
        expect(page.get_by_test_id("stream-status")).to_contain_text("live")
        banner = page.get_by_test_id("stuck-banner")
        expect(banner).to_be_visible(timeout=RUN_TIMEOUT)
        page.evaluate("window.notReloaded = true")
    finally:
        httpx.post(f"{closed_url}/api/jobs/{job['id']}/abort", headers=auth("operator"), timeout=30)
    expect(page.get_by_test_id("state")).to_have_text("aborted", timeout=RUN_TIMEOUT)  # from the stream
    assert page.evaluate("window.notReloaded")

    assert f"{closed_url}/api/jobs/{job['id']}/stream" in urls, urls
    leaked = [url for url in urls if any(token in url for token in TOKENS.values()) or "token=" in url]
    assert not leaked, leaked
    cookies = {cookie["name"]: cookie for cookie in page.context.cookies()}
    session = cookies["scrapelab_session"]
    assert session["httpOnly"] and session["sameSite"] == "Strict" and session["path"] == "/api"
    assert session["value"] not in TOKENS.values()

    page.get_by_role("button", name="Sign out").click()  # the browser's session ends with the tab's
    expect(page.get_by_test_id("who")).to_have_text("Not signed in · viewing only")
    for _ in range(50):
        if "scrapelab_session" not in {cookie["name"] for cookie in page.context.cookies()}:
            break
        page.wait_for_timeout(100)
    else:
        raise AssertionError("signing out left the session cookie in the browser")


@contextmanager
def other_site(html: str) -> Iterator[str]:
    """A page on another origin (another loopback port)."""

    class Page(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = html.encode()
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args: Any) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Page)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://localhost:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()


def test_another_site_cannot_frame_the_dashboard(browser: Any, closed_url: str) -> None:
    # Beside it, a frame of something that may be framed (the OpenAPI schema): frames do load there.
    html = f'<iframe id="dashboard" src="{closed_url}/"></iframe>'
    html += f'<iframe id="control" src="{closed_url}/openapi.json"></iframe>'
    context = browser.new_context()
    try:
        page = context.new_page()
        console: list[str] = []
        page.on("console", lambda message: console.append(message.text))
        with other_site(html) as url:
            page.goto(url)
            expect(page.frame_locator("#control").locator("body")).to_contain_text('"openapi"')
            page.wait_for_timeout(1000)  # the dashboard's frame has had its time to load
            dashboard = page.frame_locator("#dashboard")
            expect(dashboard.locator("header.top")).to_have_count(0)
        assert any("frame-ancestors" in text for text in console), console
    finally:
        context.close()
