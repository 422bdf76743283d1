"""Scraping jobs on a Franka, end to end: the service's REST API, its real worker processes, and a
real franky-sim rig process (``scrapelab franka-sim``) named in the service's robots file.

One rig serves the module's tests (each scrapes regions of its own, so no test finds its powder gone);
the tests that kill the rig get one of their own, on a loopback address of its own. Every run is short
(one or two regions of 24, one pass), and every wait is bounded: a hang fails the test.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import yaml

pytest.importorskip(
    "franky", reason="franky (the Franka driver's bindings) is not installed: pip install -e '.[franka]'"
)
pytest.importorskip(
    "franky_sim", reason="franky-sim (the Franka simulator) is not installed: pip install -e '.[franka]'"
)

from server.telemetry import free_port
from tests.robots.franka.conftest import Rig, start_rig
from tests.server.conftest import Api, make_settings, serving, worker_pid
from workflows.robots.franka.channel import RigChannel
from workflows.robots.franka.launch import spawn_rig, stop_rig

NAME = "rig-1"
STILL_M = 2e-4  # the tip moves less than 0.2 mm in 0.5 s: the arm stands still


def one_region(region: int, **more: Any) -> dict[str, Any]:
    """A scraping job on the rig: one region of the paper's 24, one pass (a few seconds)."""
    return {"robot": NAME, "policy": "scripted", "regions": 24, "passes": 1, "only_regions": [region], **more}


@pytest.fixture(scope="module")
def rig() -> Iterator[Rig]:
    started = start_rig()
    yield started
    stop_rig(started.process)


@pytest.fixture
def own_rig() -> Iterator[Rig]:
    """A rig for one test (one that kills it, and may start it again: ``process`` is the last one)."""
    started = start_rig()
    yield started
    stop_rig(started.process)


@contextmanager
def rig_service(tmp_path: Path, rig: Rig, side_channel: bool = True) -> Iterator[Api]:
    """The service on loopback with ``rig`` as its robot ``rig-1`` (flange-mounted scraper, no gripper)."""
    config = rig.entry()["config"]
    if not side_channel:
        config["side_channel"] = None  # as on a real arm: libfranka only, the powder is not measured
    robots = tmp_path / "robots.yml"
    entry = {"name": NAME, "kind": "franka", "address": rig.host, "port": 1337, "config": config}
    robots.write_text(yaml.safe_dump({"robots": [entry]}))
    # An abort retreats first (up to 80 control steps): the rig runs slower than real time on a small
    # machine, so the service waits longer for the run to end before it signals the worker.
    settings = make_settings(
        tmp_path / "data", robots=str(robots), max_concurrent_jobs=2, abort_grace_s=30.0, port=free_port()
    )
    with serving(settings) as url, httpx.Client(base_url=url, timeout=30) as client:
        yield Api(client, settings)  # type: ignore[arg-type]  # httpx.Client has the same calls


@pytest.fixture
def service(tmp_path: Path, rig: Rig) -> Iterator[Api]:
    with rig_service(tmp_path, rig) as api:
        yield api


@pytest.fixture
def own_service(tmp_path: Path, own_rig: Rig) -> Iterator[Api]:
    with rig_service(tmp_path, own_rig) as api:
        yield api


def kinds(api: Api, job_id: str) -> list[str]:
    return [event["kind"] for event in api.events(job_id)]


def scraping(job: dict[str, Any]) -> bool:
    return job["progress"].get("run_state") == "scraping"


def tip(rig: Rig) -> np.ndarray:
    """The blade tip where the rig's physics has it (base frame, m)."""
    channel = RigChannel(rig.host, rig.side_port)
    try:
        return np.asarray(channel.request("probe")["tip"], dtype=float)
    finally:
        channel.close()


def tip_motion(rig: Rig, over_s: float = 0.5) -> float:
    first = tip(rig)
    time.sleep(over_s)
    return float(np.linalg.norm(tip(rig) - first))


def moving(rig: Rig, timeout: float = 30.0) -> None:
    """Wait until the rig's arm moves (a pass under way)."""
    deadline = time.monotonic() + timeout
    while tip_motion(rig, 0.1) < STILL_M:
        assert time.monotonic() < deadline, "the arm never moved"


def released(api: Api, job_id: str, by_the_run: bool) -> None:
    """The job's worker has exited and its robot is free: with the job's end where the run let go
    of the arm itself (``by_the_run``), else only once the worker has exited (a killed worker may
    have held the connection to its last moment)."""
    deadline = time.monotonic() + 60
    while not {"robot_released", "worker_exited"} <= set(seen := kinds(api, job_id)):
        assert time.monotonic() < deadline, f"job {job_id} never released its robot or exited: {seen}"
        time.sleep(0.1)
    assert (seen.index("robot_released") < seen.index("worker_exited")) is by_the_run, seen


def free_at_its_end(api: Api, job: dict[str, Any]) -> None:
    """The job, as first seen ended, has already let go of its robot (one transaction)."""
    assert "robot_released" in kinds(api, job["id"]), kinds(api, job["id"])
    robots = {robot["name"]: robot for robot in api.client.get("/api/robots").json()}
    assert robots[NAME]["job_id"] != job["id"], robots[NAME]


def side_channel(rig: Rig, cmd: str) -> None:
    channel = RigChannel(rig.host, rig.side_port)
    try:
        assert channel.request(cmd) == {"ok": True}
    finally:
        channel.close()


# -- tests on the module's rig --------------------------------------------------------------------


def test_a_scraping_job_on_the_rig_succeeds_with_the_rigs_powder(service: Api, rig: Rig) -> None:
    job = service.submit("scrape", {**one_region(0), "only_regions": [0, 1]})
    assert job["robot"] == {"name": NAME, "kind": "franka", "address": rig.host, "port": 1337}
    done = service.wait(job["id"], "succeeded", timeout=120)
    assert done["robot"]["name"] == NAME and done["exit_reason"]
    result = done["result"]
    assert result["passes_done"] == 2 and result["regions_scraped"] == [0, 1]
    assert result["powder_measured"] is True
    assert 0.0 < result["powder_recovered"] <= 1.0  # the rig's powder map, swept by the blade
    # two regions of 24 never reach the 95 % target: the reason gives the rig's figure against it
    assert result["target_met"] is False and "% of the powder was recovered (target 95 %)" in done["exit_reason"]
    free_at_its_end(service, done)
    assert {"tool_taken", "vial_rotated"} <= set(kinds(service, job["id"]))
    released(service, job["id"], by_the_run=True)


def test_a_jammed_scraper_needs_attention_then_unjam_and_reset_complete_the_run(service: Api, rig: Rig) -> None:
    # Three passes: on a loaded machine the first may be over before the test has looked at the blade.
    job = service.submit("scrape", one_region(2, passes=3))
    service.wait(job["id"], "running", until=scraping, timeout=60)
    # Jammed once the blade is on its way (jammed at the start pose, the retreat would have nowhere to go).
    start, deadline = tip(rig), time.monotonic() + 30
    while np.linalg.norm(tip(rig) - start) < 0.008:
        assert service.job(job["id"])["state"] == "running", "the run ended before the blade was seen moving"
        assert time.monotonic() < deadline, "the blade never left its start pose"
    side_channel(rig, "jam")  # the blade wedged in the vial: no motion of the arm moves it
    try:
        waiting = service.wait(job["id"], "needs_attention", timeout=60)
    finally:
        side_channel(rig, "unjam")  # the operator frees it (never leave the module's rig jammed)
    assert "stuck" in waiting["progress"]["run_reason"], waiting["progress"]
    assert "stuck" in kinds(service, job["id"])
    response = service.post(job["id"], "reset")
    assert response.status_code == 200, response.text
    done = service.wait(job["id"], "succeeded", timeout=90)
    assert done["result"]["passes_done"] == 3 and done["result"]["powder_measured"] is True
    events = service.events(job["id"])
    assert next(e for e in events if e["kind"] == "reset")["by"] == "olive"
    transitions = [e["data"]["to"] for e in events if e["kind"] == "state"]
    assert transitions == ["running", "needs_attention", "running", "succeeded"]


def test_abort_during_a_pass_ends_the_job_and_leaves_the_arm_still(service: Api, rig: Rig) -> None:
    job = service.submit("scrape", one_region(3, passes=3))
    service.wait(job["id"], "running", until=scraping, timeout=60)
    moving(rig)  # some steps into the pass
    response = service.post(job["id"], "abort")
    assert response.status_code == 200, response.text
    done = service.wait(job["id"], "aborted", timeout=60)
    assert done["exit_reason"] == "aborted by olive"
    assert done["result"]["passes_done"] < 3
    assert tip_motion(rig) < STILL_M, "the arm still moves after the abort"


def test_a_second_job_for_the_robot_waits_for_the_first_then_runs(service: Api) -> None:
    first = service.submit("scrape", one_region(4))
    service.wait(first["id"], "running", timeout=30)
    second = service.submit("scrape", one_region(5))
    deadline = time.monotonic() + 10
    while not (queued := service.job(second["id"]))["queue_reason"]:
        assert time.monotonic() < deadline, "the second job never said why it waits"
        time.sleep(0.1)
    assert queued["state"] == "queued"
    assert queued["queue_reason"] == f"waiting for robot {NAME}: busy with job {first['id']}"
    # it waits as long as the first job runs (two slots: only the robot holds it back)
    deadline = time.monotonic() + 90
    while service.job(first["id"])["state"] == "running":
        assert service.job(second["id"])["state"] == "queued"
        assert time.monotonic() < deadline, "the first job never ended"
        time.sleep(0.1)
    assert service.wait(first["id"], "succeeded", timeout=90)["result"]["passes_done"] == 1
    done = service.wait(second["id"], "succeeded", timeout=90)
    assert done["result"]["passes_done"] == 1 and done["queue_reason"] is None
    released = next(e for e in service.events(first["id"]) if e["kind"] == "robot_released")
    assert done["started_at"] >= released["created_at"]


@pytest.mark.process  # its worker process is killed
def test_a_killed_worker_fails_its_job_the_arm_stops_and_the_robot_is_free_again(service: Api, rig: Rig) -> None:
    job = service.submit("scrape", one_region(6, passes=3))
    service.wait(job["id"], "running", until=scraping, timeout=60)
    moving(rig)  # killed while the arm moves
    os.kill(worker_pid(job, service.settings), signal.SIGKILL)
    killed = time.monotonic()
    done = service.wait(job["id"], "failed", timeout=60)
    assert "killed by SIGKILL" in done["exit_reason"]
    # libfranka (franky-sim here) stops an arm whose controller went silent: no one has to (the
    # deadline is a loaded machine's, not the rig's: it stops within its communication timeout)
    while tip_motion(rig) >= STILL_M:
        assert time.monotonic() - killed < 30, "the arm still moves after its worker was killed"
    released(service, job["id"], by_the_run=False)
    after = service.submit("scrape", one_region(7))
    assert service.wait(after["id"], "succeeded", timeout=90)["result"]["passes_done"] == 1


# -- tests that kill their rig ----------------------------------------------------------------------


def kill_while_scraping(api: Api, rig: Rig, job_id: str) -> dict[str, Any]:
    """Kill the rig's process mid-pass; the job asks for a person within a bounded time."""
    api.wait(job_id, "running", until=scraping, timeout=60)
    moving(rig)
    rig.process.kill()
    rig.process.wait(10)
    waiting = api.wait(job_id, "needs_attention", timeout=30)  # bounded: the connection's timeout
    assert "robot unreachable" in waiting["progress"]["run_reason"], waiting["progress"]
    assert "robot_unreachable" in kinds(api, job_id)
    return waiting


def test_killing_the_rig_asks_a_person_and_abort_ends_the_job(own_service: Api, own_rig: Rig) -> None:
    job = own_service.submit("scrape", one_region(0, passes=3))
    kill_while_scraping(own_service, own_rig, job["id"])
    assert own_service.post(job["id"], "abort").status_code == 200
    done = own_service.wait(job["id"], "aborted", timeout=30)
    assert done["exit_reason"].startswith("aborted by olive")
    free_at_its_end(own_service, done)
    released(own_service, job["id"], by_the_run=True)


def test_a_rig_back_after_it_was_lost_is_reconnected_by_reset_and_the_run_completes(
    own_service: Api, own_rig: Rig
) -> None:
    job = own_service.submit("scrape", one_region(0))
    kill_while_scraping(own_service, own_rig, job["id"])
    # The arm is back (the same address, the same side channel): a reset connects again and resumes.
    own_rig.process = spawn_rig(own_rig.host, own_rig.side_port)
    assert own_service.post(job["id"], "reset").status_code == 200
    done = own_service.wait(job["id"], "succeeded", timeout=90)
    assert done["result"]["passes_done"] == 1 and done["result"]["powder_measured"] is True
    events = own_service.events(job["id"])
    transitions = [e["data"]["to"] for e in events if e["kind"] == "state"]
    assert transitions == ["running", "needs_attention", "running", "succeeded"]
    assert [e["kind"] for e in events].count("robot_unreachable") == 1


def test_a_reset_while_the_rig_is_still_gone_asks_again(own_service: Api, own_rig: Rig) -> None:
    job = own_service.submit("scrape", one_region(0))
    kill_while_scraping(own_service, own_rig, job["id"])
    assert own_service.post(job["id"], "reset").status_code == 200
    try:
        deadline = time.monotonic() + 30
        while kinds(own_service, job["id"]).count("robot_unreachable") < 2:  # the run asked again
            assert time.monotonic() < deadline, kinds(own_service, job["id"])
            time.sleep(0.1)
        own_service.supervised(rounds=10)  # the run's state message is applied by now
        asking = own_service.job(job["id"])
        assert asking["progress"]["run_state"] == "needs_attention"
        assert asking["reset_requested_by"] is None  # the run has answered: another reset is welcome
        assert asking["state"] == "needs_attention", [
            (e["message"], e["data"]) for e in own_service.events(job["id"]) if e["kind"] == "state"
        ]
    finally:
        own_service.post(job["id"], "abort")  # whatever the record says, the run ends
    assert own_service.wait(job["id"], "aborted", timeout=30)["exit_reason"].startswith("aborted by olive")
