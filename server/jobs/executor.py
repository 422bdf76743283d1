"""Where workers run, behind a small interface: local OS processes today.

An ``Executor`` launches a worker for a job directory, re-attaches to one after a restart of the
service, and supplies the job's ``Transport`` (transport.py: how the supervisor reads the worker's
messages and sends it commands); a ``WorkerHandle`` says whether it still runs and delivers signals
to it. The Ray executor (ray_executor.py) implements the same protocols and nothing above them
changes.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from server.jobs import channel
from server.jobs.transport import JobDirectory, Transport


class ExecutorUnavailable(RuntimeError):
    """The executor cannot answer now (its cluster or a worker's host is slow or cut off): the
    supervisor asks again later; it is not a fault of the job's record, nor a bug to trace."""


@dataclass(frozen=True)
class ExitStatus:
    code: int | None  # the exit code, or None when it died of a signal or is unknown
    signal: str | None = None
    known: bool = True  # False: the worker was not our child (re-attached), its status is lost
    cause: str | None = None  # what the executor knows of an end it did not see (e.g. "node lost: ...")

    def describe(self) -> str:
        if self.cause:
            return self.cause
        if self.signal:
            return f"killed by {self.signal}"
        if not self.known:
            return "exit status unknown (the worker was not started by this service process)"
        return f"exit code {self.code}"


class WorkerHandle(Protocol):
    worker_id: str

    def poll(self) -> ExitStatus | None:
        """None while the worker runs; how it ended, once it has."""
        ...

    def send_signal(self, sig: signal.Signals) -> None:
        """Deliver ``sig`` to the worker and every process it started."""
        ...


class Executor(Protocol):
    name: str

    def launch(self, job_id: str, run_dir: Path, env: dict[str, str]) -> WorkerHandle: ...

    def attach(self, worker_id: str, run_dir: Path) -> WorkerHandle | None:
        """The handle of a worker started by an earlier life of the service, or None if it is gone."""
        ...

    def transport(self, run_dir: Path) -> Transport:
        """The link to the job's worker (its messages, heartbeat, exit record; its commands)."""
        ...


@runtime_checkable
class KeepsHosts(Protocol):
    """An executor whose jobs have hosts that outlive their workers (the Ray executor's actors):
    each is removed once the job's files are back, and a service that stopped in between leaves it
    behind, holding its node's process and any robot it needed. Its successor releases those."""

    def leftover_hosts(self) -> list[str]:
        """The ids of the jobs that have a host now, whatever their state."""
        ...

    def release(self, job_id: str, run_dir: Path) -> None:
        """The job's end is recorded: its files come back (where they can), its host and any worker
        it still has go."""
        ...

    def robot_held(self, robot: str) -> str | None:
        """Why a job on ``robot`` cannot be placed now (a host holds the robot), or None."""
        ...


@runtime_checkable
class Closeable(Protocol):
    """An executor that holds something of its own (the Ray executor's driver), let go at shutdown."""

    def close(self) -> None: ...


@runtime_checkable
class RobotPlacement(Protocol):
    """An executor whose nodes hold robots (the Ray executor): which node holds each."""

    def robot_nodes(self) -> dict[str, dict[str, Any]]:
        """Per robot name: ``node`` (its id), ``address``, ``connected``."""
        ...


def process_start_time(pid: int) -> str | None:
    """The kernel's start time of ``pid`` (clock ticks since boot): with the pid, a process's identity."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    # The command name (field 2) may hold spaces and parentheses: split after its closing one.
    fields = stat[stat.rindex(")") + 2 :].split()
    if fields[0] == "Z":  # a zombie has ended; only its parent's wait() is left
        return None
    return fields[19]


def _kill_group(pgid: int, sig: signal.Signals) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


class LocalProcess:
    """A worker that is our child: exact exit codes and signals."""

    def __init__(self, process: subprocess.Popen[bytes], worker_id: str) -> None:
        self.process = process
        self.worker_id = worker_id

    def poll(self) -> ExitStatus | None:
        code = self.process.poll()
        if code is None:
            return None
        _kill_group(self.process.pid, signal.SIGKILL)  # whatever it started and left behind
        if code < 0:
            return ExitStatus(code=None, signal=signal.Signals(-code).name)
        return ExitStatus(code=code)

    def send_signal(self, sig: signal.Signals) -> None:
        if self.process.poll() is None:
            _kill_group(self.process.pid, sig)


class AttachedProcess:
    """A worker started by an earlier life of the service (its parent is now init)."""

    def __init__(self, pid: int, start_time: str, worker_id: str) -> None:
        self.pid = pid
        self.start_time = start_time
        self.worker_id = worker_id

    def alive(self) -> bool:
        return process_start_time(self.pid) == self.start_time

    def poll(self) -> ExitStatus | None:
        if self.alive():
            return None
        _kill_group(self.pid, signal.SIGKILL)
        return ExitStatus(code=None, known=False)

    def send_signal(self, sig: signal.Signals) -> None:
        if self.alive():
            _kill_group(self.pid, sig)


class LocalProcessExecutor:
    """Each job in its own process group (``start_new_session``), so that a signal reaches every
    process of the job (an experiment's seeds too) and a service restart reaches none."""

    name = "local"

    def __init__(self, command: Sequence[str] = (sys.executable, "-m", "server.worker")) -> None:
        self.command = tuple(command)  # how a worker starts; the job's directory is its last argument

    def transport(self, run_dir: Path) -> Transport:
        return JobDirectory(run_dir)

    def launch(self, job_id: str, run_dir: Path, env: dict[str, str]) -> WorkerHandle:
        log = open(run_dir / channel.LOG, "ab")  # noqa: SIM115  (the child holds it; we close our copy)
        try:
            process = subprocess.Popen(
                [*self.command, str(run_dir)],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env={**os.environ, **env},
                start_new_session=True,
                close_fds=True,
            )
        finally:
            log.close()
        handle = LocalProcess(process, f"{process.pid}:{process_start_time(process.pid) or '?'}")
        try:
            channel.write_worker_id(run_dir, handle.worker_id)
        except OSError:  # a worker nobody could find again after a crash must not run at all
            _kill_group(process.pid, signal.SIGKILL)
            process.wait()
            raise
        return handle

    def attach(self, worker_id: str, run_dir: Path) -> WorkerHandle | None:
        pid_text, _, start = worker_id.partition(":")
        if not pid_text.isdigit():
            return None
        handle = AttachedProcess(int(pid_text), start, worker_id)
        return handle if handle.alive() else None
