"""The service's own viewer processes across a crash: ``scrapelab serve`` killed with SIGKILL leaves
no Rerun viewer or replay holding its ports, and the restarted service runs a viewer of its own."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from server.settings import Settings
from server.telemetry import RERUN_VIEWER_PATH, LiveViewers, free_port
from server.viewer_processes import Identity, ProcessRecords, holders, terminate
from tests.server.conftest import TOKEN_SETTING, auth, kill_leftover_workers
from tests.server.processes import ServiceProcess

# The live viewers' and replays' processes, left behind by a killed service and ended.
pytestmark = pytest.mark.process

QUICK_SCRAPE = {"policy": "scripted", "regions": 1, "passes": 1}


def _stat(pid: int) -> list[str]:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat[stat.rindex(")") + 2 :].split()


def parent_of(pid: int) -> int:
    return int(_stat(pid)[1])


def stop(process: Identity) -> None:
    """SIGSTOP, and wait until it has taken: a SIGTERM still pending with it would be taken first."""
    os.kill(process.pid, signal.SIGSTOP)
    deadline = time.monotonic() + 10
    while _stat(process.pid)[0] != "T":
        assert time.monotonic() < deadline, f"{process.describe()} does not stop"
        time.sleep(0.02)


def environment_of(pid: int) -> dict[str, str]:
    entries = Path(f"/proc/{pid}/environ").read_bytes().decode(errors="replace").split("\0")
    return dict(entry.split("=", 1) for entry in entries if "=" in entry)


def analytics_enabled(env: dict[str, str]) -> bool:
    """What Rerun reads for a process with this environment (its analytics.json)."""
    settings = Path(env["XDG_CONFIG_HOME"]) / "rerun" / "analytics.json"
    return bool(json.loads(settings.read_text())["analytics_enabled"]) or env.get("FORCE_RERUN_ANALYTICS") == "1"


def listener(port: int) -> Identity:
    found = holders(port)
    assert found and len(found) == 1, f"expected one process listening on {port}, found {found}"
    return found[0]


def wait_gone(process: Identity, timeout: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout
    while process.alive():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


class Service:
    """``scrapelab serve`` with the live Rerun viewer on fixed ports, restartable on the same data."""

    def __init__(self, tmp_path: Path) -> None:
        self.data_dir = tmp_path / "data"
        self.grpc_port, self.web_port = free_port(), free_port()
        self.process = ServiceProcess(
            self.data_dir,
            tmp_path / "service.log",
            rerun_viewer="true",
            rerun_grpc_port=self.grpc_port,
            rerun_web_port=self.web_port,
        )
        self.process.env["XDG_CACHE_HOME"] = str(tmp_path / "cache")  # Rerun's settings, analytics off, there
        self.seen: list[Identity] = []  # every viewer and replay the test met, to end them whatever happens

    @property
    def pid(self) -> int:
        assert self.process.process is not None
        return self.process.process.pid

    def start(self) -> Service:
        self.process.start()
        return self

    def viewer(self) -> Identity:
        assert holders(self.web_port), f"no viewer on port {self.web_port}: {self.process.output()[-3000:]}"
        rerun = listener(self.web_port)
        self.seen.append(rerun)
        assert listener(self.grpc_port) == rerun  # one process serves both
        return rerun

    def submit(self, params: dict[str, Any]) -> dict[str, Any]:
        response = httpx.post(
            f"{self.process.url}/api/jobs", json={"kind": "scrape", "params": params}, headers=auth("operator")
        )
        assert response.status_code == 201, response.text
        return response.json()  # type: ignore[no-any-return]

    def job(self, job_id: str) -> dict[str, Any]:
        return httpx.get(f"{self.process.url}/api/jobs/{job_id}", timeout=10).json()  # type: ignore[no-any-return]

    def wait(self, job_id: str, until: Any, timeout: float = 90.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            job = self.job(job_id)
            if until(job):
                return job
            assert job["state"] not in ("failed", "aborted"), job
            time.sleep(0.1)
        raise AssertionError(f"job {job_id} never got there: {self.job(job_id)}")

    def replay(self, job_id: str) -> Identity:
        """Open the finished run's 3D view: a replay process of the service's, on a port of its own."""
        url = f"{self.process.url}/api/jobs/{job_id}/viser"
        response = httpx.get(url, follow_redirects=False, timeout=90, headers=auth("viewer"))
        assert response.status_code == 307, response.text
        replay = listener(int(response.headers["location"].rstrip("/").rsplit(":", 1)[1]))
        self.seen.append(replay)
        return replay

    def close(self) -> None:
        self.process.stop()
        for process in self.seen:
            if process.alive():
                terminate(process, grace_s=2.0)
        kill_leftover_workers(Settings(data_dir=self.data_dir, api_tokens=TOKEN_SETTING))


@pytest.fixture
def service(tmp_path: Path) -> Iterator[Service]:
    service = Service(tmp_path)
    try:
        yield service
    finally:
        service.close()


def run_with_live_link(service: Service) -> dict[str, Any]:
    """A quick scraping run, seen while it runs: its Rerun link is on the live stream and answers."""
    job = service.submit(QUICK_SCRAPE)
    running = service.wait(job["id"], lambda j: j["state"] == "running" or j["state"] == "succeeded")
    assert running["state"] == "running", "the run ended before it was seen running"
    link = running["viewers"]["rerun"]
    assert link and f"{RERUN_VIEWER_PATH}?url=rerun%2Bhttp" in link, running["viewers"]
    assert httpx.get(link, timeout=10).status_code == 200  # the service's copy of the viewer's page
    return service.wait(job["id"], lambda j: j["state"] == "succeeded")


def test_after_a_kill_9_the_restarted_service_runs_its_own_viewer(service: Service) -> None:
    service.start()
    first_service, old_viewer = service.pid, service.viewer()
    assert parent_of(old_viewer.pid) == first_service and "--serve-web" in old_viewer.cmdline
    finished = run_with_live_link(service)
    old_replay = service.replay(finished["id"])
    assert parent_of(old_replay.pid) == first_service
    for process in (old_viewer, old_replay):  # started with Rerun's usage analytics off
        assert not analytics_enabled(environment_of(process.pid)), process.describe()

    service.process.kill()
    # Neither outlives the service: the viewer gets the parent-death signal, the replay its input's end.
    assert wait_gone(old_viewer), f"the viewer outlived the service: {old_viewer.describe()}"
    assert wait_gone(old_replay), f"the replay outlived the service: {old_replay.describe()}"

    service.start()
    viewer = service.viewer()
    assert viewer != old_viewer and parent_of(viewer.pid) == service.pid
    assert not analytics_enabled(environment_of(viewer.pid))
    run_with_live_link(service)


def test_viewers_an_earlier_life_left_running_are_ended_at_the_next_start(service: Service) -> None:
    service.start()
    old_viewer = service.viewer()
    old_replay = service.replay(run_with_live_link(service)["id"])
    # Hung: stopped, they cannot act on the parent-death signal or the end of their input.
    for process in (old_viewer, old_replay):
        stop(process)
    service.process.kill()  # and reaped: its parent gone, stopped, they could not end with it
    assert old_viewer.alive() and old_replay.alive()  # orphans, holding their ports

    service.start()
    assert not old_viewer.alive() and not old_replay.alive()
    log = service.process.output()
    assert f"ended rerun, pid {old_viewer.pid}" in log and "left running by an earlier life of the service" in log
    assert f"pid {old_replay.pid} (" in log
    viewer = service.viewer()
    assert parent_of(viewer.pid) == service.pid
    run_with_live_link(service)


def test_a_port_held_by_another_program_is_named_and_the_viewer_not_started(tmp_path: Path) -> None:
    settings = Settings(
        data_dir=tmp_path / "data", api_tokens=TOKEN_SETTING, rerun_grpc_port=free_port(), rerun_web_port=free_port()
    )
    with socket.socket() as squatter:
        squatter.bind(("127.0.0.1", settings.rerun_web_port))
        squatter.listen()
        viewers = LiveViewers(settings)
        viewers.start()
        try:
            status = viewers.status
            assert status["rerun"] == "down" and viewers.rerun is None
            assert status["reason"] is not None
            assert f"port {settings.rerun_web_port} is already in use by pid {os.getpid()}" in status["reason"]
            assert "SCRAPELAB_RERUN_WEB_PORT" in status["reason"]
            assert viewers.grpc_url is None  # workers are told of no live viewer
            assert holders(settings.rerun_grpc_port) == []  # nothing was started
        finally:
            viewers.stop()
    off = LiveViewers(Settings(data_dir=tmp_path / "data", api_tokens=TOKEN_SETTING, rerun_viewer=False))
    off.start()
    assert off.status["rerun"] == "off"


def test_a_process_recorded_before_its_command_line_is_set_is_recognised_by_its_record(tmp_path: Path) -> None:
    """``Popen`` returns a moment before the kernel sets the child's new command line (it reads
    empty meanwhile: 1 in 300 starts here); a pid file written then named the wrong command, and
    the next start left that replay running (seen in CI). Made certain here: the child runs
    another command for a while before it becomes the recorded one."""
    records = ProcessRecords(tmp_path / "processes")
    records.open()
    command = [sys.executable, "-c", "import time; time.sleep(30)"]
    child = subprocess.Popen(["sh", "-c", 'sleep 0.3; exec "$@"', "sh", *command], start_new_session=True)
    try:
        records.record("replay", child.pid, command)
        (path,) = (tmp_path / "processes").glob("replay.*.json")
        recorded = Identity(**json.loads(path.read_text())["process"])
        assert recorded.cmdline == command and recorded.recognised(), recorded
    finally:
        child.kill()
        child.wait()
        records.close()
