"""A job's page while its worker starts: it says so ("Starting the worker…") instead of showing
empty panels, and shows the run's values once its first message arrives.

The workers of this service wait at a gate (a file ``go`` in the job's directory) before they start,
so the page is seen, for certain, before the run's first message.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from server.jobs.executor import LocalProcessExecutor
from server.settings import Settings
from server.telemetry import free_port
from tests.e2e.conftest import dashboard_tab, screenshot
from tests.server.conftest import STUCK_SCRAPE, Api, make_settings, serving

# sh -c GATE <python> <job directory>: wait for the test to open the gate, then be the worker.
GATE = 'while [ ! -e "$1/go" ]; do sleep 0.05; done; exec "$0" -m server.worker "$1"'
RUN_TIMEOUT = 90_000  # ms


class HeldService:
    def __init__(self, url: str, api: Api, settings: Settings) -> None:
        self.url = url
        self.api = api
        self.settings = settings

    def open_gate(self, job_id: str) -> None:
        (self.settings.jobs_dir / job_id / "go").touch()


@pytest.fixture(scope="module")
def held(tmp_path_factory: pytest.TempPathFactory) -> Iterator[HeldService]:
    settings = make_settings(tmp_path_factory.mktemp("held") / "data", max_concurrent_jobs=4, port=free_port())
    executor = LocalProcessExecutor(command=("sh", "-c", GATE, sys.executable))
    with serving(settings, executor) as url, httpx.Client(base_url=url, timeout=30) as client:
        # httpx.Client has the calls of the TestClient that Api expects
        yield HeldService(url, Api(client, settings), settings)  # type: ignore[arg-type]
        for job_dir in settings.jobs_dir.glob("*"):  # a worker still at its gate ends at once
            Path(job_dir / "go").touch()


@pytest.fixture
def page(browser: Any, held: HeldService) -> Iterator[Any]:
    yield from dashboard_tab(browser, held.url)


def test_a_scraping_run_says_it_starts_until_its_first_message_then_shows_it(page: Any, held: HeldService) -> None:
    job = held.api.submit("scrape", STUCK_SCRAPE)  # stuck at region 0, pass 0: it waits, with its events
    try:
        page.goto(f"/#/jobs/{job['id']}")
        expect(page.get_by_test_id("state")).to_have_text("running")
        notice = page.get_by_test_id("starting")
        expect(notice).to_have_text("Starting the worker…")
        expect(page.get_by_test_id("chart-empty")).to_have_text(["Starting the worker…"] * 3)  # Fz, drag, height
        expect(page.get_by_test_id("powder-map")).to_have_text("Starting the worker…")
        expect(page.get_by_test_id("stream-status")).to_contain_text("live")
        screenshot(page, "scrape-starting")

        held.open_gate(job["id"])
        expect(notice).to_be_hidden(timeout=RUN_TIMEOUT)
        expect(page.get_by_test_id("fz")).to_have_text(re.compile(r"^-?\d+\.\d N$"))
        expect(page.get_by_test_id("region")).to_have_text("1 of 2")
        expect(page.locator("polyline.series").first).to_be_attached()
        expect(page.get_by_test_id("chart-empty")).to_have_count(0)

        # The event log marks events by the severity the published schema gives their kind.
        expect(page.get_by_test_id("stuck-banner")).to_be_visible(timeout=RUN_TIMEOUT)
        log = page.get_by_test_id("event-log")

        def entry(kind: str) -> Any:
            return log.locator("li").filter(has=page.locator(f'.event-kind[data-kind="{kind}"]')).first

        expect(entry("stuck")).to_have_attribute("data-severity", "error")
        expect(entry("stuck")).to_have_class(re.compile(r"\bimportant\b"))
        expect(entry("fault_injected")).to_have_attribute("data-severity", "warning")
        expect(entry("tool_taken")).to_have_attribute("data-severity", "info")
        expect(entry("tool_taken")).not_to_have_class(re.compile(r"\bimportant\b"))
        screenshot(page, "scrape-started")
    finally:
        held.open_gate(job["id"])
        held.api.post(job["id"], "abort")


@pytest.mark.parametrize(
    ("kind", "params"),
    [
        ("train", {"algo": "sac", "preset": "cpu", "steps": 300, "eval": {"every": 150, "episodes": 1}}),
        ("evaluate", {"policy": "default", "episodes": 1}),
    ],
)
def test_training_and_evaluation_pages_say_the_worker_starts(
    page: Any, held: HeldService, kind: str, params: dict[str, Any]
) -> None:
    job = held.api.submit(kind, params)
    try:
        page.goto(f"/#/jobs/{job['id']}")
        expect(page.get_by_test_id("state")).to_have_text("running")
        expect(page.get_by_test_id("starting")).to_have_text("Starting the worker…")
        if kind == "train":
            expect(page.get_by_test_id("chart-empty")).to_have_text(["Starting the worker…", "Starting the worker…"])
        screenshot(page, f"{kind}-starting")
    finally:
        held.api.post(job["id"], "abort")
    expect(page.get_by_test_id("state")).to_have_text("aborted", timeout=RUN_TIMEOUT)
    expect(page.get_by_test_id("starting")).to_be_hidden()
