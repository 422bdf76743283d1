"""The files through which the service and a worker talk, in the job's directory.

They outlive both processes, which is what lets a restarted service re-attach to a running job:

- ``job.json``       the job, as the worker runs it (written by the service before launch)
- ``messages.jsonl`` worker -> service: the protocol messages of workflows/scraping/protocol.py
  (state, event, progress, telemetry, metrics, result), one JSON object a line
- ``commands.jsonl`` service -> worker: ``{"cmd": "abort" | "reset", "by": ...}``, appended
- ``heartbeat``      touched by the worker every second
- ``exit.json``      the worker's own record of how it ended (state, reason, result)
- ``worker.log``     the worker's stdout and stderr
- ``worker.id``      the worker's identity (pid:start time), written by the service as it launches it,
  so a service that died before recording it still finds the worker
"""

from __future__ import annotations

import json
import os
import shutil
import threading
import time
from pathlib import Path
from typing import Any

from workflows.scraping.protocol import CommandQueue, parse_command
from workflows.training.artifacts import atomic_write_text

JOB_FILE = "job.json"
MESSAGES = "messages.jsonl"
COMMANDS = "commands.jsonl"
HEARTBEAT = "heartbeat"
EXIT = "exit.json"
LOG = "worker.log"
WORKER_ID = "worker.id"
INTERNAL_FILES = frozenset({JOB_FILE, COMMANDS, HEARTBEAT, EXIT, WORKER_ID})


def write_job_file(run_dir: Path, job_id: str, kind: str, params: dict[str, Any]) -> None:
    """Write ``job.json`` whole, or raise OSError (a full disk: ENOSPC) leaving no directory it made."""
    made = not run_dir.exists()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run_dir / JOB_FILE, json.dumps({"id": job_id, "kind": kind, "params": params}, indent=2))
    except OSError:
        if made:
            shutil.rmtree(run_dir, ignore_errors=True)
        raise


def read_messages(run_dir: Path, offset: int) -> tuple[list[dict[str, Any]], int]:
    """Complete lines of ``messages.jsonl`` from byte ``offset``; returns them and the new offset.

    A line still being written (no newline yet) is left for the next read.
    """
    path = run_dir / MESSAGES
    try:
        with open(path, "rb") as handle:
            handle.seek(offset)
            chunk = handle.read()
    except FileNotFoundError:
        return [], offset
    end = chunk.rfind(b"\n")
    if end < 0:
        return [], offset
    messages = []
    for line in chunk[: end + 1].splitlines():
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            continue  # a torn line from a killed worker: nothing after it is lost
        if isinstance(item, dict):
            messages.append(item)
    return messages, offset + end + 1


def send_command(run_dir: Path, cmd: str, by: str | None) -> None:
    line = json.dumps({"cmd": cmd, "by": by}) + "\n"
    fd = os.open(run_dir / COMMANDS, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.write(fd, line.encode())  # one write of a short line with O_APPEND: never interleaved
    finally:
        os.close(fd)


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


def read_exit(run_dir: Path) -> dict[str, Any] | None:
    try:
        data = json.loads((run_dir / EXIT).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


class MessageWriter:
    """The worker's end of ``messages.jsonl``: thread-safe, each line flushed as it is written.

    Telemetry frames are thinned to at most ``telemetry_hz`` per second of wall-clock: a simulated
    run goes 15x faster than real time, and a viewer needs no more than a screen shows.
    """

    def __init__(self, run_dir: Path, telemetry_hz: float = 30.0) -> None:
        self._file = open(run_dir / MESSAGES, "a", buffering=1)  # noqa: SIM115  (open for the worker's life)
        self._lock = threading.Lock()
        self._min_period = 1.0 / telemetry_hz
        self._last_telemetry = float("-inf")

    def __call__(self, msg: dict[str, Any]) -> None:
        if msg.get("type") == "telemetry":
            now = time.monotonic()
            if now - self._last_telemetry < self._min_period:
                return
            self._last_telemetry = now
        line = json.dumps(msg, default=str) + "\n"
        with self._lock:
            self._file.write(line)
            self._file.flush()

    def close(self) -> None:
        with self._lock:
            self._file.close()


class CommandFileReader(threading.Thread):
    """The worker's end of ``commands.jsonl``: new lines go into a CommandQueue."""

    def __init__(self, run_dir: Path, commands: CommandQueue, period_s: float = 0.1) -> None:
        super().__init__(name="job-commands", daemon=True)
        self.path = run_dir / COMMANDS
        self.commands = commands
        self.period_s = period_s
        self._offset = 0

    def run(self) -> None:
        while True:
            try:
                with open(self.path, "rb") as handle:
                    handle.seek(self._offset)
                    chunk = handle.read()
            except FileNotFoundError:
                chunk = b""
            end = chunk.rfind(b"\n")
            if end >= 0:
                self._offset += end + 1
                for line in chunk[: end + 1].decode().splitlines():
                    try:
                        self.commands.put_command(parse_command(line))
                    except ValueError:
                        continue
            time.sleep(self.period_s)


class Heartbeat(threading.Thread):
    """Touches ``heartbeat`` every ``period_s``: the service's sign that the worker still runs."""

    def __init__(self, run_dir: Path, period_s: float = 1.0) -> None:
        super().__init__(name="job-heartbeat", daemon=True)
        self.path = run_dir / HEARTBEAT
        self.period_s = period_s

    def run(self) -> None:
        while True:
            self.path.touch()
            time.sleep(self.period_s)
