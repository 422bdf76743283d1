"""How the supervisor hears a worker and speaks to it: one small interface, whatever runs the worker.

The supervisor reads a worker's messages, heartbeat, identity and exit record, and sends it
commands, through a :class:`Transport` only. Its executor supplies one per job: a worker on this
machine talks through the files of its job directory (:class:`JobDirectory`, the files of
``channel.py``); an executor whose workers run elsewhere supplies a transport of its own, and
nothing above it changes.

A transport returns messages as the worker wrote them (wire dicts, read position included, so a
restarted service resumes where the last one stopped); the supervisor parses them with the
vocabulary of ``workflows/messages.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

from server.jobs import channel
from workflows.messages import Command


class Transport(Protocol):
    """One job's link to its worker."""

    def read_messages(self, offset: int) -> tuple[list[dict[str, Any]], int]:
        """The worker's complete messages from read position ``offset``, and the next position."""
        ...

    def send_command(self, command: Command) -> None:
        """Deliver ``command`` to the worker (raises OSError when it cannot be delivered)."""
        ...

    def heartbeat_age(self) -> float | None:
        """Seconds since the worker's last heartbeat; None before its first."""
        ...

    def read_exit(self) -> dict[str, Any] | None:
        """The worker's own record of how it ended (state, reason, result); None until it wrote it."""
        ...

    def read_worker_id(self) -> str | None:
        """The worker's identity, as recorded when it was launched."""
        ...

    def log_tail(self, lines: int = 1) -> str:
        """The last lines of the worker's output, for a failure's reason."""
        ...


class JobDirectory:
    """The transport of a worker on this machine: the files of its job directory."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir

    def read_messages(self, offset: int) -> tuple[list[dict[str, Any]], int]:
        return channel.read_messages(self.run_dir, offset)

    def send_command(self, command: Command) -> None:
        channel.send_command(self.run_dir, command)

    def heartbeat_age(self) -> float | None:
        return channel.heartbeat_age(self.run_dir)

    def read_exit(self) -> dict[str, Any] | None:
        return channel.read_exit(self.run_dir)

    def read_worker_id(self) -> str | None:
        return channel.read_worker_id(self.run_dir)

    def log_tail(self, lines: int = 1) -> str:
        return channel.log_tail(self.run_dir, lines)
