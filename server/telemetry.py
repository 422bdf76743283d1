"""The service's live viewers: a Rerun gRPC proxy with the web viewer bundled in rerun-sdk (one for
all jobs, a child process), a port for each scraping run's viser view (served by its worker), and
viser replays of finished runs (child processes started on demand, stopped when idle)."""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from server.jobs.states import ACTIVE, JobState
from server.models import Job
from server.settings import Settings

logger = logging.getLogger("scrapelab.telemetry")

RECORDING = "recording.rrd"
REPLAY_IDLE_S = 15 * 60.0


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def _wait_http(url: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError), urllib.request.urlopen(url, timeout=1):
            return True
        time.sleep(0.2)
    return False


def _stop(process: subprocess.Popen[bytes]) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGTERM)
    try:
        process.wait(timeout=5)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=5)


@dataclass
class _Replay:
    process: subprocess.Popen[bytes]
    port: int
    last_used: float


class LiveViewers:
    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.rerun: subprocess.Popen[bytes] | None = None
        self.grpc_port = settings.rerun_grpc_port
        self.web_port = settings.rerun_web_port
        self._replays: dict[str, _Replay] = {}
        self._lock = threading.Lock()

    @property
    def public_host(self) -> str:
        if self.settings.public_host:
            return self.settings.public_host
        return "localhost" if self.settings.host in ("0.0.0.0", "::") else self.settings.host

    @property
    def rerun_up(self) -> bool:
        return self.rerun is not None and self.rerun.poll() is None

    @property
    def grpc_url(self) -> str | None:
        """Where workers stream (on this machine)."""
        return f"rerun+http://127.0.0.1:{self.grpc_port}/proxy" if self.rerun_up else None

    # -- life ---------------------------------------------------------------------------------
    def start(self) -> None:
        if not self.settings.rerun_viewer:
            return
        rerun = Path(sys.executable).with_name("rerun")
        command = [str(rerun) if rerun.exists() else "rerun", "--serve-web", "--bind", self.settings.host]
        command += ["--port", str(self.grpc_port), "--web-viewer-port", str(self.web_port)]
        command += ["--server-memory-limit", self.settings.rerun_memory_limit, "--hide-welcome-screen"]
        log = open(self.settings.data_dir / "rerun.log", "ab")  # noqa: SIM115  (the child holds it)
        try:
            self.rerun = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        except OSError as err:
            logger.warning("no live Rerun viewer (%s): recordings are still written", err)
            return
        finally:
            log.close()
        if not _wait_http(f"http://127.0.0.1:{self.web_port}/", timeout=20):
            logger.warning("the Rerun viewer did not come up (see %s)", self.settings.data_dir / "rerun.log")
            _stop(self.rerun)
            self.rerun = None
            return
        logger.info("Rerun web viewer on http://%s:%d (gRPC %d)", self.public_host, self.web_port, self.grpc_port)

    def stop(self) -> None:
        if self.rerun is not None:
            _stop(self.rerun)
        with self._lock:
            for replay in self._replays.values():
                _stop(replay.process)
            self._replays.clear()

    # -- for the supervisor ---------------------------------------------------------------------
    def worker_env(self, job: Job) -> dict[str, str]:
        """What a worker needs to stream: the gRPC proxy, and for a scraping run its viser port."""
        env = {}
        if self.grpc_url:
            env["SCRAPELAB_RERUN_GRPC"] = self.grpc_url
        if job.kind == "scrape" and self.settings.viser_view:
            job.viser_port = free_port()
            env["SCRAPELAB_VISER_PORT"] = str(job.viser_port)
            env["SCRAPELAB_VISER_HOST"] = self.settings.host
        return env

    # -- for the API ----------------------------------------------------------------------------
    def links(self, job: Job) -> dict[str, str | None]:
        host = self.public_host
        recording = Path(job.run_dir) / RECORDING
        links: dict[str, str | None] = {
            "recording": f"/api/jobs/{job.id}/recording.rrd" if recording.exists() else None,
            "rerun": None,
            "viser": None,
        }
        active = JobState(job.state) in ACTIVE
        if self.rerun_up:
            if active:
                source = f"rerun+http://{host}:{self.grpc_port}/proxy"
            elif links["recording"]:
                source = f"http://{host}:{self.settings.port}{links['recording']}"
            else:
                source = None
            if source:
                links["rerun"] = f"http://{host}:{self.web_port}/?url={quote(source, safe='')}"
        if job.kind == "scrape":
            if active and job.viser_port:
                links["viser"] = f"http://{host}:{job.viser_port}/"
            elif not active and (Path(job.run_dir) / "messages.jsonl").exists():
                links["viser"] = f"http://{host}:{self.settings.port}/api/jobs/{job.id}/viser"
        return links

    def replay(self, job: Job) -> int:
        """The port of a viser replay of this finished run, started if need be."""
        with self._lock:
            self._reap()
            replay = self._replays.get(job.id)
            if replay is not None and replay.process.poll() is None:
                replay.last_used = time.monotonic()
                port = replay.port
            else:
                port = self._start_replay(job)
        # Started by this request or by another one a moment ago: either way, wait until it answers.
        if not _wait_http(f"http://127.0.0.1:{port}/", timeout=60):
            raise RuntimeError(f"the replay of job {job.id} did not start (see its replay.log)")
        return port

    def _start_replay(self, job: Job) -> int:
        """A replay process for ``job`` (called under the lock)."""
        port = free_port()
        command = [sys.executable, "-m", "server.replay", job.run_dir, "--host", self.settings.host]
        log = open(Path(job.run_dir) / "replay.log", "ab")  # noqa: SIM115  (the child holds it)
        try:
            process = subprocess.Popen(
                [*command, "--port", str(port)], stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )
        finally:
            log.close()
        self._replays[job.id] = _Replay(process, port, time.monotonic())
        return port

    def _reap(self) -> None:
        now = time.monotonic()
        for job_id, replay in list(self._replays.items()):
            if replay.process.poll() is not None or now - replay.last_used > REPLAY_IDLE_S:
                _stop(replay.process)
                del self._replays[job_id]
