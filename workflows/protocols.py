"""The interfaces between the layers: where a run's messages go (:class:`Sink`), where its commands
come from (:class:`CommandSource`) and what chooses its actions (:class:`Policy`).

A producer (a scraping run, the trainer, an evaluation) takes a sink and a command source and knows
nothing of files, Rerun or viser: the edges (the worker, the CLI) wire those in.
"""

from __future__ import annotations

import queue
from collections.abc import Iterable
from typing import Any, Protocol

import numpy as np

from workflows.messages import Command, CommandName, Message


class Sink(Protocol):
    """Takes a run's messages as they happen; must not block the run for long (a slow consumer
    thins telemetry, it never makes the robot wait)."""

    def __call__(self, msg: Message, /) -> None: ...


def null_sink(msg: Message, /) -> None:
    """A sink that drops everything."""


def fan_out(sinks: Iterable[Sink]) -> Sink:
    """One sink that passes each message to every one of ``sinks``, in order."""
    targets = list(sinks)

    def send(msg: Message, /) -> None:
        for sink in targets:
            sink(msg)

    return send


class CommandSource(Protocol):
    """Where a run's commands come from (an operator through the service, the CLI's prompt)."""

    def poll(self) -> list[Command]:
        """The commands that have arrived, without waiting."""
        ...

    def wait(self, timeout: float) -> Command | None:
        """The next command, waiting up to ``timeout`` seconds for one."""
        ...


class Policy(Protocol):
    """Chooses an action for an observation (an SB3 model, the scripted controller)."""

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[np.ndarray, Any]: ...


class CommandQueue:
    """A :class:`CommandSource` fed from any thread (a file reader, the CLI prompt, a test)."""

    def __init__(self) -> None:
        self._queue: queue.Queue[Command] = queue.Queue()

    def put(self, cmd: CommandName | str, by: str | None = None) -> None:
        self._queue.put(Command(cmd=CommandName(cmd), by=by))

    def put_command(self, command: Command) -> None:
        self._queue.put(command)

    def poll(self) -> list[Command]:
        commands = []
        while True:
            try:
                commands.append(self._queue.get_nowait())
            except queue.Empty:
                return commands

    def wait(self, timeout: float) -> Command | None:
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None
