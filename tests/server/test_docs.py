"""The API docs at ``/docs`` (Swagger UI) and ``/redoc`` leave nothing to other hosts: every file they
load comes from the service itself (no CDN), checked over HTTP and in a real headless Chromium
against a real uvicorn service."""

from __future__ import annotations

import re
from collections.abc import Iterator
from html.parser import HTMLParser
from pathlib import Path
from typing import Any
from urllib.parse import urljoin, urlsplit

import pytest
from playwright.sync_api import expect

from server.telemetry import free_port
from tests.e2e.conftest import CHROMIUM_ARGS, launch_chromium
from tests.server.conftest import Api, make_settings, serving

CONTENT_TYPES = {".js": "javascript", ".css": "text/css", ".png": "image/png"}
# Each page, with the files its HTML loads: Swagger UI's script and stylesheet and the favicon;
# ReDoc's script and the favicon.
PAGES = {"/docs": 3, "/redoc": 2}


class AssetUrls(HTMLParser):
    """The URLs a browser loads for a page: ``script src``, ``link href``, ``img src``."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        wanted = {"script": "src", "link": "href", "img": "src"}.get(tag)
        self.urls.extend(value for name, value in attrs if name == wanted and value)


def asset_urls(html: str) -> list[str]:
    parser = AssetUrls()
    parser.feed(html)
    return parser.urls


@pytest.mark.parametrize("page_path", PAGES)
def test_docs_page_loads_its_files_from_the_service(service: Api, page_path: str) -> None:
    response = service.client.get(page_path)
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/html")
    html = response.text
    assert "/openapi.json" in html

    base = str(service.client.base_url)
    other_hosts = [url for url in re.findall(r"https?://[^\s'\"<>)]+", html) if not url.startswith(base)]
    assert not other_hosts, f"{page_path} names other hosts: {other_hosts}"

    urls = asset_urls(html)
    assert len(urls) == PAGES[page_path], urls
    for url in urls:
        assert urlsplit(urljoin(base + page_path, url)).netloc == urlsplit(base).netloc, url
        asset = service.client.get(url)
        assert asset.status_code == 200, url
        assert CONTENT_TYPES[Path(urlsplit(url).path).suffix] in asset.headers["content-type"], url


def test_redoc_logo_and_oauth2_redirect_are_served(service: Api) -> None:
    logo = service.client.get("/redoc/logo-mini.svg")  # where ReDoc's script asks for it
    assert logo.status_code == 200
    assert logo.headers["content-type"].startswith("image/svg+xml")
    redirect = service.client.get("/docs/oauth2-redirect")
    assert redirect.status_code == 200
    assert "swaggerUIRedirectOauth2" in redirect.text
    assert not re.search(r"https?://", redirect.text)


@pytest.fixture(scope="module")
def service_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    settings = make_settings(tmp_path_factory.mktemp("docs") / "data", port=free_port())
    with serving(settings) as url:
        yield url


@pytest.fixture(scope="module")
def chromium(playwright: Any) -> Iterator[Any]:
    browser = launch_chromium(playwright, CHROMIUM_ARGS)
    yield browser
    browser.close()


@pytest.mark.parametrize("page_path", PAGES)
def test_docs_render_in_a_browser_with_no_request_to_another_host(
    chromium: Any, service_url: str, page_path: str
) -> None:
    requested: list[str] = []
    failed: list[str] = []
    errors: list[str] = []
    page = chromium.new_page()
    try:
        page.on("request", lambda request: requested.append(request.url))
        page.on("response", lambda response: response.ok or failed.append(f"{response.status} {response.url}"))
        page.on("pageerror", lambda err: errors.append(str(err)))
        page.goto(f"{service_url}{page_path}")
        expect(page.locator("body")).to_contain_text("/api/jobs", timeout=15_000)  # the operations
        page.wait_for_load_state("networkidle")
    finally:
        page.close()

    service_host = urlsplit(service_url).netloc
    local = ("data", "blob")  # made in the page itself
    elsewhere = [url for url in requested if urlsplit(url).scheme not in local and urlsplit(url).netloc != service_host]
    assert not elsewhere, f"{page_path} asked other hosts: {elsewhere}"
    assert len(requested) > PAGES[page_path], requested  # the page, its files, the schema
    assert not failed, f"{page_path} loaded files that failed: {failed}"
    assert not errors, f"JavaScript errors on {page_path}: {errors}"
