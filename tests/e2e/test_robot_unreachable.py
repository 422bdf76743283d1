"""A run whose arm stops answering asks a person on its page, and says what to look at: the arm's
connection, not a stuck scraper. The run is real: a franky-sim rig process, killed mid-pass."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from playwright.sync_api import expect

pytest.importorskip(
    "franky", reason="franky (the Franka driver's bindings) is not installed: pip install -e '.[franka]'"
)
pytest.importorskip(
    "franky_sim", reason="franky-sim (the Franka simulator) is not installed: pip install -e '.[franka]'"
)

from tests.e2e.conftest import dashboard_tab, screenshot, sign_in_as
from tests.robots.franka.conftest import Rig, start_rig
from tests.server.conftest import Api
from tests.server.test_franka_jobs import kill_while_scraping, one_region, rig_service
from workflows.robots.franka.launch import stop_rig


@pytest.fixture
def rig() -> Iterator[Rig]:
    started = start_rig()
    yield started
    stop_rig(started.process)


@pytest.fixture
def service(tmp_path: Any, rig: Rig) -> Iterator[Api]:
    with rig_service(tmp_path, rig) as api:
        yield api


def test_an_unreachable_arm_is_shown_as_such_and_abort_ends_the_run(browser: Any, service: Api, rig: Rig) -> None:
    job = service.submit("scrape", one_region(0))
    kill_while_scraping(service, rig, job["id"])
    for page in dashboard_tab(browser, str(service.client.base_url)):
        sign_in_as(page, "operator")
        page.goto(f"/#/jobs/{job['id']}")
        banner = page.get_by_test_id("stuck-banner")
        expect(banner).to_be_visible()
        expect(banner.get_by_role("heading")).to_have_text("The robot does not answer: the run is waiting for you")
        expect(banner.get_by_test_id("banner-what-to-do")).to_contain_text("Reset reconnects")
        expect(page.get_by_test_id("run-reason")).to_contain_text("robot unreachable")
        screenshot(page, "scrape-robot-unreachable")
    assert service.post(job["id"], "abort").status_code == 200
    assert service.wait(job["id"], "aborted", timeout=60)["state"] == "aborted"
