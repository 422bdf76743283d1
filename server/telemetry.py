"""The service's live viewers: a Rerun gRPC proxy with the web viewer bundled in rerun-sdk (one for
all jobs, a child process), a port for each scraping run's viser view (served by its worker), and
viser replays of finished runs (child processes started on demand, each ending itself once no browser
has watched it for ``SCRAPELAB_REPLAY_IDLE_S``, started again when asked for again); and the
repair of a recording whose writer was killed.

The viewer and the replays are the service's own: they end with it (the viewer by the kernel's
parent-death signal, a replay when the pipe from the service closes), and one that outlived an
earlier life of the service anyway is ended at the next start (server/viewer_processes.py). Every
process the service starts runs with Rerun's usage analytics off (server/rerun_command.py).
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, TypedDict
from urllib.parse import quote

from server import rerun_command, viewer_processes
from server.jobs.states import ACTIVE, JobState
from server.models import Job
from server.settings import Settings
from workflows.files import read_json

logger = logging.getLogger("scrapelab.telemetry")

RECORDING = "recording.rrd"
PARTIAL_RECORDING = "recording.partial.rrd"
RERUN_VIEWER_PATH = "/api/rerun-viewer/"  # the web viewer's files, under a policy (server/api/routes/viewer.py)
VIEWER_START_S = 20.0
REPLAY_START_S = 60.0


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def _origin(host: str, port: int) -> str | None:
    """``http://host:port`` as a Content-Security-Policy source; None for an IPv6 address (a
    source cannot name one)."""
    return None if ":" in host else f"http://{host}:{port}"


def _wait_http(url: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError), urllib.request.urlopen(url, timeout=1):
            return True
        time.sleep(0.2)
    return False


def _wait_ready(process: subprocess.Popen[bytes], ports: list[int], url: str, timeout: float) -> str | None:
    """None once ``process``, our child, listens on every port and answers at ``url``; otherwise
    what went wrong. An answer alone proves nothing: another process may hold the port."""
    deadline = time.monotonic() + timeout
    while not all(viewer_processes.listens(process.pid, port) for port in ports):
        if process.poll() is not None:
            return f"exited at start with code {process.returncode}"
        if time.monotonic() > deadline:
            return f"did not listen on port {', '.join(map(str, ports))} within {timeout:.0f} s"
        time.sleep(0.1)
    if not _wait_http(url, max(deadline - time.monotonic(), 1.0)):
        return f"did not answer at {url}"
    if process.poll() is not None:
        return f"exited at start with code {process.returncode}"
    return None


def _stop(process: subprocess.Popen[bytes]) -> None:
    if process.stdin is not None:
        process.stdin.close()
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


class ViewerStatus(TypedDict):
    rerun: Literal["up", "down", "off"]
    reason: str | None


class LiveViewers:
    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.rerun: subprocess.Popen[bytes] | None = None
        self.grpc_port = settings.rerun_grpc_port
        self.web_port = settings.rerun_web_port
        self.processes = viewer_processes.ProcessRecords(settings.data_dir / viewer_processes.PROCESS_DIR)
        self._rerun_problem: str | None = "not started"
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
    def status(self) -> ViewerStatus:
        """Whether the live Rerun viewer is up ("up", "down", "off") and, when not, why."""
        if not self.settings.rerun_viewer:
            return {"rerun": "off", "reason": "turned off (SCRAPELAB_RERUN_VIEWER=false)"}
        if self.rerun_up:
            return {"rerun": "up", "reason": None}
        if self.rerun is not None:
            log = self.settings.data_dir / "rerun.log"
            return {"rerun": "down", "reason": f"it exited with code {self.rerun.returncode} (see {log})"}
        return {"rerun": "down", "reason": self._rerun_problem}

    @property
    def grpc_url(self) -> str | None:
        """Where workers stream (on this machine)."""
        return f"rerun+http://127.0.0.1:{self.grpc_port}/proxy" if self.rerun_up else None

    @property
    def web_viewer_upstream(self) -> str:
        """Where the service fetches the web viewer's files from (Rerun's own web server)."""
        host = self.settings.host
        local = "127.0.0.1" if host in ("0.0.0.0", "::", "localhost") else host
        return f"http://{f'[{local}]' if ':' in local else local}:{self.web_port}"

    @property
    def service_origins(self) -> list[str]:
        """This service as the browser reaches it: by the links' host, or by loopback names."""
        hosts = dict.fromkeys([self.public_host, "localhost", "127.0.0.1"])
        return [origin for host in hosts if (origin := _origin(host, self.settings.port))]

    @property
    def grpc_origins(self) -> list[str]:
        """The gRPC proxy as the links name it (any http origin where it is an IPv6 address)."""
        return [_origin(self.public_host, self.grpc_port) or "http:"]

    # -- life ---------------------------------------------------------------------------------
    def start(self) -> None:
        """End what an earlier life of the service left running, then start the Rerun viewer.

        .. warning:: Call it from a thread that lives as long as the service (the lifespan's): the
           viewer ends when that thread does (see viewer_processes.die_with_parent).
        """
        self.processes.open()
        for done in self.processes.end_left_over():
            logger.warning("%s", done)
        if not self.settings.rerun_viewer:
            return
        problem = self._start_rerun()
        if problem is not None:
            self._rerun_problem = problem
            logger.warning("no live Rerun viewer: %s; recordings are still written", problem)
            return
        logger.info("Rerun web viewer on http://%s:%d (gRPC %d)", self.public_host, self.web_port, self.grpc_port)

    def keep_up(self) -> None:
        """Start the viewer again if it is down: it died, or its ports were held when this service
        started (a standby beside the active service's viewer, which is gone once it takes over).

        .. warning:: The same thread rule as ``start``: the supervisor's thread calls it.
        """
        with self._lock:
            self._reap()  # a replay that ended when idle leaves no record behind
        if not self.settings.rerun_viewer or self.rerun_up:
            return
        if self.rerun is not None:
            logger.warning("the Rerun viewer exited (code %s): starting it again", self.rerun.returncode)
            self.rerun = None
            self.processes.forget("rerun")
        problem = self._start_rerun()
        if problem != self._rerun_problem:
            if problem is None:
                logger.info(
                    "Rerun web viewer on http://%s:%d (gRPC %d)", self.public_host, self.web_port, self.grpc_port
                )
            else:
                logger.warning("no live Rerun viewer: %s; recordings are still written", problem)
        self._rerun_problem = problem

    def _start_rerun(self) -> str | None:
        """Start the viewer; None once it is up and ours, otherwise why it is not."""
        ports = {self.grpc_port: "SCRAPELAB_RERUN_GRPC_PORT", self.web_port: "SCRAPELAB_RERUN_WEB_PORT"}
        for port, setting in ports.items():
            held = self._port_holder(port)
            if held is not None:
                return f"port {port} is already in use by {held}: end it, or set {setting} to a free port"
        command = [str(rerun_command.RERUN), "--serve-web", "--bind", self.settings.host]
        command += ["--port", str(self.grpc_port), "--web-viewer-port", str(self.web_port)]
        command += ["--server-memory-limit", self.settings.rerun_memory_limit, "--hide-welcome-screen"]
        log = open(self.settings.data_dir / "rerun.log", "ab")  # noqa: SIM115  (the child holds it)
        try:
            process = subprocess.Popen(
                viewer_processes.die_with_parent(command),
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=rerun_command.rerun_environ(),
                start_new_session=True,
            )
        except OSError as err:
            return f"it could not be started ({err})"
        finally:
            log.close()
        problem = _wait_ready(process, list(ports), f"http://127.0.0.1:{self.web_port}/", VIEWER_START_S)
        if problem is not None:
            _stop(process)
            return f"it {problem} (see {self.settings.data_dir / 'rerun.log'})"
        self.rerun = process
        self.processes.record("rerun", process.pid, command)
        return None

    def _port_holder(self, port: int) -> str | None:
        """Who listens on ``port`` already, in words (None: nobody)."""
        holders = viewer_processes.holders(port)
        if holders == []:
            return None
        if holders is None:
            return "a process this service cannot see (another user's?)"
        words = []
        for holder in holders:
            owner = self.processes.owner_of(holder.pid)
            service = f", the viewer of the scrapelab service pid {owner.pid} on this data directory" if owner else ""
            words.append(holder.describe() + service)
        return "; ".join(words)

    def stop(self) -> None:
        if self.rerun is not None:
            _stop(self.rerun)
            self.processes.forget("rerun")
        with self._lock:
            for job_id, replay in self._replays.items():
                _stop(replay.process)
                self.processes.forget(f"replay-{job_id}")
            self._replays.clear()
        self.processes.close()

    # -- for the supervisor ---------------------------------------------------------------------
    def worker_env(self, job: Job) -> dict[str, str]:
        """What a worker needs to stream: the gRPC proxy, and for a scraping run its viser port;
        Rerun's analytics off."""
        env = rerun_command.analytics_off_env()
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
            if source:  # the service's copy of the viewer, under its policy: no usage events leave
                viewer = f"http://{host}:{self.settings.port}{RERUN_VIEWER_PATH}"
                links["rerun"] = f"{viewer}?url={quote(source, safe='')}"
        if job.kind == "scrape":
            if active and job.viser_port:
                links["viser"] = f"http://{host}:{job.viser_port}/"
            elif not active and (Path(job.run_dir) / "messages.jsonl").exists():
                links["viser"] = f"http://{host}:{self.settings.port}/api/jobs/{job.id}/viser"
        return links

    def replay(self, job: Job, may_start: bool = True) -> int:
        """The port of a viser replay of this finished run, started if need be (and ``may_start``).

        Raises LookupError when none runs and it may not start one; RuntimeError, saying what to
        do, when it would have to start one while ``settings.max_replays`` are running (each holds a
        few hundred MB), or when the one started does not answer."""
        with self._lock:
            self._reap()
            replay = self._replays.get(job.id)
            if replay is not None and replay.process.poll() is None:
                replay.last_used = time.monotonic()
            elif not may_start:
                raise LookupError(f"no replay of job {job.id} runs")
            elif len(self._replays) >= self.settings.max_replays:
                raise RuntimeError(
                    f"{len(self._replays)} 3D replays are running, the most this service runs at once "
                    f"(SCRAPELAB_MAX_REPLAYS={self.settings.max_replays}): close a 3D view and try again (an "
                    f"unwatched replay ends after {self.settings.replay_idle_s:g} s)"
                )
            else:
                replay = self._start_replay(job)
        # Started by this request or by another one a moment ago: either way, wait until it answers.
        problem = _wait_ready(replay.process, [replay.port], f"http://127.0.0.1:{replay.port}/", REPLAY_START_S)
        if problem is not None:
            raise RuntimeError(f"the replay of job {job.id} {problem} (see its replay.log)")
        return replay.port

    def _start_replay(self, job: Job) -> _Replay:
        """A replay process for ``job`` (called under the lock). It ends when its standard input
        does: when this service stops or dies (a request's thread may not live long enough for the
        parent-death signal)."""
        port = free_port()
        command = [sys.executable, "-m", "server.replay", job.run_dir, "--host", self.settings.host]
        log = open(Path(job.run_dir) / "replay.log", "ab")  # noqa: SIM115  (the child holds it)
        command += ["--port", str(port), "--until-stdin-closes", "--idle-exit", f"{self.settings.replay_idle_s:g}"]
        try:
            process = subprocess.Popen(
                command,
                stdin=subprocess.PIPE,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=rerun_command.rerun_environ(),
                start_new_session=True,
            )
        finally:
            log.close()
        self.processes.record(f"replay-{job.id}", process.pid, command)
        replay = self._replays[job.id] = _Replay(process, port, time.monotonic())
        return replay

    def _reap(self) -> None:
        """Forget the replays that have ended (idle: no browser for ``replay_idle_s``)."""
        for job_id, replay in list(self._replays.items()):
            if replay.process.poll() is not None:
                _stop(replay.process)  # closes our end of its input; it has gone already
                self.processes.forget(f"replay-{job_id}")
                del self._replays[job_id]

    @property
    def replays(self) -> dict[str, int]:
        """The replays running now: job id -> port."""
        with self._lock:
            return {job_id: r.port for job_id, r in self._replays.items() if r.process.poll() is None}


def finalize_recording(run_dir: Path, timeout_s: float = 120.0) -> str | None:
    """Check a finished job's recordings (an experiment's, one per ``seed_<S>``) and repair those
    whose writer was killed.

    None when they are fine or absent; otherwise a line for the job's events. A recording cut
    short (its writer killed: no footer, perhaps a torn last message) is rewritten whole from what
    decodes and replaces it atomically; the original stays beside it as ``recording.partial.rrd``.
    Idempotent (a repaired recording is fine), never raises, and takes at most about ``timeout_s``
    (a full 24x5 scraping run's 8 MB recording: ~0.3 s to find it fine, ~0.5 s to repair it).
    """
    deadline = time.monotonic() + timeout_s
    notes = []
    rebuilt = _rebuild_if_never_written(run_dir, timeout_s)
    if rebuilt is not None:
        notes.append(rebuilt)
    for path in [run_dir / RECORDING, *sorted(run_dir.glob(f"seed_*/{RECORDING}"))]:
        note = _finalize(path, max(deadline - time.monotonic(), 1.0))
        if note is not None:
            notes.append(note if path.parent == run_dir else f"{path.parent.name}: {note}")
    return "; ".join(notes) or None


def _rebuild_if_never_written(run_dir: Path, timeout_s: float) -> str | None:
    """A scraping run killed before its recorder had written anything: its recording, rebuilt in
    a process of its own (rerun stays out of the web process) from its messages."""
    if (run_dir / RECORDING).exists() or not (run_dir / "messages.jsonl").exists():
        return None
    job = read_json(run_dir / "job.json")
    if not isinstance(job, dict) or job.get("kind") != "scrape":
        return None
    try:
        done = subprocess.run(
            [sys.executable, "-m", "server.recording_rebuild", str(run_dir)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            env=rerun_command.rerun_environ(),
        )
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"the recording was never written and could not be rebuilt from the job's messages ({err})"
    if done.returncode == 1:
        return None  # nothing to record: the run had sent no telemetry yet
    if done.returncode != 0:
        why = (done.stderr.strip().splitlines() or ["unknown error"])[-1]
        return f"the recording was never written and could not be rebuilt from the job's messages ({why})"
    return (
        "the recording was never written (the worker ended before its recorder had started): rebuilt "
        f"from the job's messages, {done.stdout.strip()} (the live stream's 30 per second)"
    )


def _finalize(path: Path, timeout_s: float) -> str | None:
    repaired = path.with_name(f".{RECORDING}.repair-{os.getpid()}-{threading.get_ident()}")
    deadline = time.monotonic() + timeout_s
    try:
        if not path.exists():
            return None
        if path.stat().st_size == 0:
            return "recording is empty: its writer died before writing any of it"
        problem = rerun_command.verify(path, timeout_s)
        if problem is None:
            return None
        chunks = rerun_command.rewrite(path, repaired, max(deadline - time.monotonic(), 1.0))
        if chunks == 0:
            return f"recording is partial: nothing in it decodes ({problem})"
        still = rerun_command.verify(repaired, max(deadline - time.monotonic(), 1.0))
        if still is not None:
            return f"recording is partial: {problem}; its repair does not verify either ({still})"
        partial = path.with_name(PARTIAL_RECORDING)
        partial.unlink(missing_ok=True)
        try:
            os.link(path, partial)
        except OSError:  # a file system without hard links
            shutil.copyfile(path, partial)
        os.replace(repaired, path)
        return (
            f"the recording was cut short ({problem}): repaired, {chunks} chunks kept; "
            f"the original is kept as {PARTIAL_RECORDING}"
        )
    except subprocess.TimeoutExpired:
        return f"recording is partial: checking it took over {timeout_s:.0f} s, it was left as it is"
    except (OSError, RuntimeError) as err:
        return f"recording is partial: it could not be checked or repaired ({err})"
    finally:
        repaired.unlink(missing_ok=True)
