"""Robots on the dashboard (issue 15): the scrape form offers the service's robots with their
states, the jobs list and a job's page say which robot a job runs on, and a job queued for a busy
robot says what it waits for.

The service has two Franka robots on loopback: ``panda-1`` where nothing listens (unreachable) and
``panda-2`` on a plain TCP listener of the test (reachable). Its workers wait at a gate, so a job
holds ``panda-2`` for as long as the test looks.
"""

from __future__ import annotations

import re
import socket
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from server.jobs.executor import LocalProcessExecutor
from server.telemetry import free_port
from tests.e2e.conftest import dashboard_tab, screenshot, sign_in_as
from tests.server.conftest import Api, make_settings, serving
from tests.server.test_robots import GATE, ONE_PASS, robots_file


class RobotService:
    def __init__(self, url: str, api: Api, jobs_dir: Path) -> None:
        self.url = url
        self.api = api
        self.jobs_dir = jobs_dir


@pytest.fixture(scope="module")
def robot_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RobotService]:
    root = tmp_path_factory.mktemp("robots")
    with socket.create_server(("127.0.0.1", 0)) as listener:
        robots = robots_file(root / "robots.yml", listener.getsockname()[1])
        settings = make_settings(root / "data", robots=str(robots), max_concurrent_jobs=4, port=free_port())
        executor = LocalProcessExecutor(command=("sh", "-c", GATE, sys.executable))
        with serving(settings, executor) as url, httpx.Client(base_url=url, timeout=30) as client:
            # httpx.Client has the calls of the TestClient that Api expects
            yield RobotService(url, Api(client, settings), settings.jobs_dir)  # type: ignore[arg-type]
            for job_dir in settings.jobs_dir.glob("*"):  # a worker still at its gate ends at once
                (job_dir / "go").touch()


@pytest.fixture
def page(browser: Any, robot_service: RobotService) -> Iterator[Any]:
    yield from dashboard_tab(browser, robot_service.url)


def test_the_scrape_form_offers_the_robots_and_a_queued_job_says_what_it_waits_for(
    page: Any, robot_service: RobotService
) -> None:
    sign_in_as(page, "operator")
    page.goto("/#/new/scrape")
    robot = page.get_by_test_id("robot-select")
    expect(robot).to_have_value("sim")  # the default: the built-in simulation
    options = robot.locator("option")
    expect(options).to_have_count(3)
    expect(options.nth(0)).to_have_text(re.compile(r"^sim · the built-in simulation"))
    expect(options.nth(1)).to_have_text("panda-1 · Franka at 127.0.0.3 · unreachable")
    expect(options.nth(2)).to_have_text("panda-2 · Franka at 127.0.0.1 · idle")
    screenshot(page, "scrape-form-robots")

    # From the form: a run on panda-2 (its worker waits at the gate, holding the robot).
    robot.select_option("panda-2")
    page.get_by_label("Policy").select_option("scripted")
    page.get_by_label("Regions around the wall").fill("1")
    page.get_by_label("Passes per region").fill("1")
    page.get_by_test_id("submit").click()
    expect(page).to_have_url(re.compile(r"#/jobs/\w+$"))
    first_id = page.url.rsplit("/", 1)[-1]
    expect(page.get_by_test_id("job-robot")).to_have_text(re.compile(r"on panda-2 \(Franka at 127\.0\.0\.1:\d+\)"))
    expect(page.get_by_test_id("state")).to_have_text("running")
    assert robot_service.api.job(first_id)["params"]["robot"] == "panda-2"

    second = robot_service.api.submit("scrape", {**ONE_PASS, "robot": "panda-2"})
    try:
        waits = f"waiting for robot panda-2: busy with job {first_id}"
        page.goto(f"/#/jobs/{second['id']}")
        expect(page.get_by_test_id("state")).to_have_text("queued")
        expect(page.get_by_test_id("queue-reason")).to_contain_text(waits)
        expect(page.get_by_test_id("starting").first).to_have_text(f"Queued: {waits}.")
        screenshot(page, "scrape-waiting-for-robot")

        page.goto("/#/")
        row = page.locator(f'tr[data-job="{second["id"]}"]')
        expect(row.locator("[data-robot]")).to_have_text("panda-2")
        expect(row).to_contain_text(waits)

        page.goto("/#/new/scrape")
        expect(page.get_by_test_id("robot-select").locator("option").nth(2)).to_have_text(
            f"panda-2 · Franka at 127.0.0.1 · busy with job {first_id}, 1 queued"
        )
    finally:
        for job_id in (second["id"], first_id):
            robot_service.api.post(job_id, "abort")
            (robot_service.jobs_dir / job_id / "go").touch()
