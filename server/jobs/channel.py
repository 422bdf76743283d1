"""The files through which the service and a worker talk, in the job's directory.

They outlive both processes, which is what lets a restarted service re-attach to a running job:

- ``job.json``       the job, as the worker runs it (written by the service before launch): id, kind,
  params and, for a scraping job, its robot
- ``messages.jsonl`` worker -> service: the run's messages (workflows/messages.py: state, event,
  progress, telemetry, metrics, result), one JSON object a line
- ``commands.jsonl`` service -> worker: its commands (``{"v": 2, "cmd": "abort" | "reset", "by": ...}``),
  appended
- ``heartbeat``      touched by the worker every second
- ``exit.json``      the worker's own record of how it ended (state, reason, result)
- ``worker.log``     the worker's stdout and stderr
- ``worker.id``      the worker's identity (pid:start time), written by the service as it launches it,
  so a service that died before recording it still finds the worker
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import threading
import time
from pathlib import Path
from typing import Any

from workflows.files import (
    JsonLinesTail,
    JsonLinesWriter,
    append_jsonl,
    atomic_write_json,
    atomic_write_text,
    read_json,
    read_jsonl_from,
)
from workflows.messages import Command, Message, TelemetryMessage, parse_command, to_wire
from workflows.protocols import CommandQueue

JOB_FILE = "job.json"
MESSAGES = "messages.jsonl"
COMMANDS = "commands.jsonl"
HEARTBEAT = "heartbeat"
EXIT = "exit.json"
LOG = "worker.log"
WORKER_ID = "worker.id"
INTERNAL_FILES = frozenset({JOB_FILE, COMMANDS, HEARTBEAT, EXIT, WORKER_ID})

logger = logging.getLogger("scrapelab.channel")


def write_job_file(
    run_dir: Path, job_id: str, kind: str, params: dict[str, Any], robot: dict[str, Any] | None = None
) -> None:
    """Write ``job.json`` whole, or raise OSError (a full disk: ENOSPC) leaving no directory it made.

    ``robot``: a scraping job's robot as its worker drives it (name, kind, address, port, config).
    The file is internal (never served): a robot's configuration may hold secrets.
    """
    made = not run_dir.exists()
    job: dict[str, Any] = {"id": job_id, "kind": kind, "params": params}
    if robot is not None:
        job["robot"] = robot
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(run_dir / JOB_FILE, job)
    except OSError:
        if made:
            shutil.rmtree(run_dir, ignore_errors=True)
        raise


def read_job_file(run_dir: Path) -> dict[str, Any]:
    """``job.json``: the job as its worker runs it (id, kind, params); raises ValueError if unreadable."""
    job = read_json(run_dir / JOB_FILE)
    if not isinstance(job, dict) or not {"id", "kind", "params"} <= set(job):
        raise ValueError(f"{run_dir / JOB_FILE} is missing or not a job (id, kind, params)")
    return job


def read_messages(run_dir: Path, offset: int) -> tuple[list[dict[str, Any]], int]:
    """Complete lines of ``messages.jsonl`` from byte ``offset`` (wire dicts); returns them and the
    new offset. A line still being written (no newline yet) is left for the next read."""
    return read_jsonl_from(run_dir / MESSAGES, offset)


def send_command(run_dir: Path, command: Command) -> None:
    """Append ``command`` to ``commands.jsonl`` (one write of a whole line: never interleaved)."""
    append_jsonl(run_dir / COMMANDS, to_wire(command))


def heartbeat_age(run_dir: Path) -> float | None:
    try:
        return time.time() - (run_dir / HEARTBEAT).stat().st_mtime
    except FileNotFoundError:
        return None


def write_worker_id(run_dir: Path, worker_id: str) -> None:
    atomic_write_text(run_dir / WORKER_ID, worker_id + "\n")


def read_worker_id(run_dir: Path) -> str | None:
    try:
        return (run_dir / WORKER_ID).read_text().strip() or None
    except OSError:
        return None


def write_exit(run_dir: Path, outcome: dict[str, Any]) -> None:
    atomic_write_json(run_dir / EXIT, outcome)


def read_exit(run_dir: Path) -> dict[str, Any] | None:
    data = read_json(run_dir / EXIT)
    return data if isinstance(data, dict) else None


# What libraries print as they start or stop: never why a worker ended.
LIBRARY_CHATTER = re.compile(r"^\s*(pybullet build time:|argv\[0\]=|\(viser\) |startThreads |b3Printf: )")
DISK_FULL = re.compile(r"\[Errno 28\]|No space left on device|ENOSPC")


def log_tail(run_dir: Path, lines: int = 1, limit: int = 300) -> str:
    """The last ``lines`` non-blank lines of the worker's output (at most ``limit`` characters),
    libraries' start-up and shut-down lines left out."""
    try:
        with open(run_dir / LOG, "rb") as handle:
            handle.seek(0, os.SEEK_END)
            handle.seek(max(0, handle.tell() - 4096))
            text = handle.read().decode(errors="replace")
    except FileNotFoundError:
        return ""
    found = [line for line in text.splitlines() if line.strip() and not LIBRARY_CHATTER.match(line)]
    return " | ".join(found[-lines:])[-limit:] if found else ""


def disk_full(run_dir: Path, output: str = "") -> bool:
    """Whether the job directory's disk is full now, or the worker's last output says it was."""
    if DISK_FULL.search(output):
        return True
    try:
        stats = os.statvfs(run_dir)
    except OSError:
        return False
    return stats.f_bavail * stats.f_frsize < 1 << 20  # under 1 MiB: not even a log line fits for long


class MessageWriter:
    """The worker's end of ``messages.jsonl``: a :class:`~workflows.protocols.Sink`, thread-safe,
    each line written whole as it comes.

    Telemetry frames are thinned to at most ``telemetry_hz`` per second of wall-clock: a simulated
    run goes 15x faster than real time, and a viewer needs no more than a screen shows.
    """

    def __init__(self, run_dir: Path, telemetry_hz: float = 30.0) -> None:
        self._file = JsonLinesWriter(run_dir / MESSAGES)
        self._lock = threading.Lock()
        self._min_period = 1.0 / telemetry_hz
        self._last_telemetry = float("-inf")

    def __call__(self, msg: Message, /) -> None:
        if isinstance(msg, TelemetryMessage):
            with self._lock:
                now = time.monotonic()
                if now - self._last_telemetry < self._min_period:
                    return
                self._last_telemetry = now
        self._file.write(to_wire(msg))

    def close(self) -> None:
        self._file.close()


class CommandFileReader(threading.Thread):
    """The worker's end of ``commands.jsonl``: new complete lines go into a CommandQueue, in order;
    a line that is not a command is logged and skipped."""

    def __init__(self, run_dir: Path, commands: CommandQueue, period_s: float = 0.1) -> None:
        super().__init__(name="job-commands", daemon=True)
        self.commands = commands
        self.period_s = period_s
        self._tail = JsonLinesTail(run_dir / COMMANDS)
        self._stopped = threading.Event()

    def stop(self) -> None:
        self._stopped.set()

    def read(self) -> int:
        """Take the commands appended since the last read; how many."""
        taken = 0
        for line in self._tail.read():
            try:
                command = parse_command(line)
            except ValueError as err:
                logger.warning("%s: %s: skipped", self._tail.path, err)
                continue
            self.commands.put_command(command)
            taken += 1
        return taken

    def run(self) -> None:
        while not self._stopped.is_set():
            self.read()
            self._stopped.wait(self.period_s)


class Heartbeat(threading.Thread):
    """Touches ``heartbeat`` every ``period_s``: the service's sign that the worker still runs."""

    def __init__(self, run_dir: Path, period_s: float = 1.0) -> None:
        super().__init__(name="job-heartbeat", daemon=True)
        self.path = run_dir / HEARTBEAT
        self.period_s = period_s
        self._stopped = threading.Event()

    def stop(self) -> None:
        self._stopped.set()

    def run(self) -> None:
        while not self._stopped.is_set():
            self.path.touch()
            self._stopped.wait(self.period_s)
