"""The supervision protocol of a scraping run: JSON lines, one message per line, both ways.

Supervisor -> run (commands)::

    {"cmd": "abort", "by": "alice"}        end the run safely (retreat if possible, tool back)
    {"cmd": "reset", "by": "alice"}        the operator freed the stuck scraper by hand: re-home, resume
    {"cmd": "heartbeat"}                   the supervisor is alive

Run -> supervisor (messages, each with ``"v": 1``, ``"type"`` and ``"t"``, wall-clock seconds)::

    {"type": "state", "state": "scraping", "reason": "..."}
    {"type": "event", "kind": "force_limit", "message": "...", "region": 3, "pass": 1, ...}
    {"type": "progress", "region": 3, "regions": 24, "pass": 1, "passes": 5, "powder_recovered": 0.12}
    {"type": "telemetry", "step": 812, "sim_time": 32.5, "joints": [7 angles, rad], "tcp": [x, y, z],
     "tcp_orientation": [x, y, z, w], "force": [Fx, Fy, Fz], "contact": true, "goal": [x, y, z],
     "region": 3, "pass": 1}
    {"type": "heartbeat", "state": "needs_attention"}      every second while waiting for an operator
    {"type": "powder", "cells": [[...], ...]}              after every pass
    {"type": "result", "summary": {...}}                   once, at the end

Plain JSON over any byte stream (a pipe to a worker process, a socket): nothing in it is Python.
Telemetry goes through a bounded queue on the consumer side; a slow consumer loses frames, the run
never waits for it.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Callable
from typing import IO, Any

VERSION = 1
COMMANDS = frozenset({"abort", "reset", "heartbeat"})

Sink = Callable[[dict[str, Any]], None]


def message(msg_type: str, /, **fields: Any) -> dict[str, Any]:
    return {"v": VERSION, "type": msg_type, "t": time.time(), **fields}


def parse_command(line: str) -> dict[str, Any]:
    """A command line; raises ValueError saying what is wrong with it."""
    try:
        command = json.loads(line)
    except json.JSONDecodeError as err:
        raise ValueError(f"not JSON: {err}") from err
    if not isinstance(command, dict) or command.get("cmd") not in COMMANDS:
        raise ValueError(f"expected {{'cmd': one of {sorted(COMMANDS)}}}, got {line.strip()[:80]!r}")
    return command


class CommandQueue:
    """Commands for a run, from any thread (the CLI prompt, a pipe reader, a test)."""

    def __init__(self) -> None:
        self._queue: queue.Queue[dict[str, Any]] = queue.Queue()

    def put(self, cmd: str, by: str | None = None) -> None:
        self._queue.put(parse_command(json.dumps({"cmd": cmd, "by": by})))

    def put_command(self, command: dict[str, Any]) -> None:
        self._queue.put(command)

    def poll(self) -> list[dict[str, Any]]:
        commands = []
        while True:
            try:
                commands.append(self._queue.get_nowait())
            except queue.Empty:
                return commands

    def wait(self, timeout: float) -> dict[str, Any] | None:
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None


def read_commands(stream: IO[str], commands: CommandQueue, on_error: Sink | None = None) -> threading.Thread:
    """Feed JSON-line commands from ``stream`` (e.g. stdin of a worker) into ``commands``."""

    def pump() -> None:
        for line in stream:
            if not line.strip():
                continue
            try:
                commands.put_command(parse_command(line))
            except ValueError as err:
                if on_error is not None:
                    on_error(message("event", kind="bad_command", message=str(err)))

    thread = threading.Thread(target=pump, name="scrape-commands", daemon=True)
    thread.start()
    return thread


def json_lines_sink(stream: IO[str]) -> Sink:
    """Write messages as JSON lines (flushed: a reader sees each one as it happens)."""
    lock = threading.Lock()

    def write(msg: dict[str, Any]) -> None:
        with lock:
            stream.write(json.dumps(msg) + "\n")
            stream.flush()

    return write
