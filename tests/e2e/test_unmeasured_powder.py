"""A scraping run whose robot cannot measure the powder (a real arm: libfranka only, no rig side
channel) says "powder not measured" on its page and in the jobs list, never a percentage or a dash.

The run is real: a franky-sim rig process driven by the service's worker, its robot entry without the
side channel, as a real cell's would be.
"""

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

from tests.e2e.conftest import dashboard_tab, screenshot
from tests.robots.franka.conftest import Rig, start_rig
from tests.server.conftest import Api
from tests.server.test_franka_jobs import one_region, rig_service
from workflows.robots.franka.launch import stop_rig


@pytest.fixture(scope="module")
def rig() -> Iterator[Rig]:
    started = start_rig()
    yield started
    stop_rig(started.process)


@pytest.fixture(scope="module")
def unmeasured_service(tmp_path_factory: pytest.TempPathFactory, rig: Rig) -> Iterator[Api]:
    with rig_service(tmp_path_factory.mktemp("unmeasured"), rig, side_channel=False) as api:
        yield api


@pytest.fixture
def page(browser: Any, unmeasured_service: Api) -> Iterator[Any]:
    yield from dashboard_tab(browser, str(unmeasured_service.client.base_url))


def test_a_run_without_powder_readings_says_powder_not_measured(page: Any, unmeasured_service: Api) -> None:
    api = unmeasured_service
    job = api.wait(api.submit("scrape", one_region(0))["id"], "succeeded", timeout=120)
    result = job["result"]
    assert result["powder_measured"] is False and result["powder_recovered"] is None
    assert result["target_met"] is None and "powder not measured" in job["exit_reason"]

    page.goto(f"/#/jobs/{job['id']}")
    expect(page.get_by_test_id("state")).to_have_text("succeeded")
    badge = page.locator("h1").get_by_test_id("powder-not-measured")
    expect(badge).to_have_text("powder not measured")
    expect(page.get_by_test_id("target-not-met")).to_have_count(0)
    expect(page.get_by_test_id("result-powder")).to_have_text("powder not measured")
    expect(page.get_by_test_id("result-target")).to_have_text("95 %: not judged (powder not measured)")
    expect(page.get_by_test_id("powder-recovered")).to_have_text("powder not measured")
    expect(page.get_by_test_id("result")).not_to_contain_text("\N{EN DASH}")  # no figure left blank
    expect(page.get_by_test_id("result")).not_to_contain_text("0.0 %")
    expect(page.get_by_test_id("powder-map")).to_contain_text("this robot cannot measure the powder")
    screenshot(page, "scrape-powder-not-measured")

    page.goto("/#/")
    row = page.locator(f'tr[data-job="{job["id"]}"]')
    expect(row.get_by_test_id("state")).to_have_text("succeeded")
    expect(row.get_by_test_id("powder-not-measured")).to_have_text("powder not measured")
    expect(row).to_contain_text("region 1 of 24, pass 1 of 1 · powder not measured")
