"""Nothing leaves the machine (issue 16): every request that every kind of page makes, its frames
(the viewers) and workers included, goes to 127.0.0.1. A request elsewhere is refused and named."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any
from urllib.parse import urlsplit

import pytest
from playwright.sync_api import expect

from tests.e2e.conftest import Service, sign_in_as
from tests.server.conftest import SMALL_SCRAPE, STUCK_SCRAPE

RUN_TIMEOUT = 180_000  # ms: a worker starts and runs on 2 busy cores
LOCAL = {"127.0.0.1"}


@pytest.fixture(scope="module")
def jobs(service: Service) -> Iterator[dict[str, str]]:
    finished = service.api.submit("scrape", SMALL_SCRAPE)
    stuck = service.api.submit("scrape", STUCK_SCRAPE)
    evaluation = service.api.submit("evaluate", {"episodes": 1})
    service.api.wait(finished["id"], "succeeded", "failed", timeout=240)  # either has a page and a report
    service.api.wait(stuck["id"], "needs_attention", timeout=240)
    service.api.wait(evaluation["id"], "succeeded", "failed", timeout=240)
    yield {"scrape": finished["id"], "stuck": stuck["id"], "evaluate": evaluation["id"]}
    service.api.post(stuck["id"], "abort")


def test_no_page_makes_a_request_outside_the_machine(page: Any, service: Service, jobs: dict[str, str]) -> None:
    seen: dict[str, list[str]] = {}
    outside: list[str] = []
    current = ["start"]

    def watch(route: Any) -> None:
        url = route.request.url
        seen.setdefault(current[0], []).append(url)
        scheme, host = urlsplit(url).scheme, urlsplit(url).hostname
        if scheme in ("http", "https", "ws", "wss") and host not in LOCAL:
            outside.append(f"{current[0]}: {url}")
            route.abort()  # and never reach it
        else:
            route.continue_()

    page.context.route("**/*", watch)
    sign_in_as(page, "operator")
    pages = {
        "jobs list": "/#/",
        "scraping form": "/#/new/scrape",
        "training form": "/#/new/train",
        "evaluation form": "/#/new/evaluate",
        "finished scraping run": f"/#/jobs/{jobs['scrape']}",
        "stuck scraping run": f"/#/jobs/{jobs['stuck']}",
        "training": f"/#/jobs/{service.experiment_id}",
        "evaluation": f"/#/jobs/{jobs['evaluate']}",
        "report": f"/#/jobs/{jobs['scrape']}/report",
        "compare": f"/#/compare?ids={jobs['scrape']},{jobs['stuck']}",
    }
    for name, url in pages.items():
        current[0] = name
        page.goto(url)
        expect(page.locator("main .page > *").first).to_be_visible()
        if "/jobs/" in url and not url.endswith("/report"):
            expect(page.get_by_test_id("event-log").locator("li").first).to_be_attached(timeout=RUN_TIMEOUT)
            # The viewers, where the page offers them: their requests count too.
            for button in (
                page.get_by_role("button", name="Show 3D view").all()
                + page.get_by_role("button", name="Show the Rerun viewer").all()
            ):
                button.click()
            for frame in page.locator("iframe").all():
                expect(frame).to_be_attached()
    for name in pages:
        assert seen.get(name), f"no request was counted for the {name} page: the watch is broken"
    assert not outside, f"requests that leave 127.0.0.1: {outside}"
