"""The service's own viewer processes (the Rerun viewer, viser replays) across its lives.

Each is recorded in a pid file in ``<data_dir>/processes/``: its pid, kernel start time and command
line, and the service process that started it. A service killed outright (``kill -9``, a crash, the
OOM killer) stops nothing, so the next start reads these files and ends what an earlier life left
running, which is then certainly ours (a pid alone may have been reused by now), and leaves alone
what another live service on the same data directory runs. A port held by anything else is found
(``/proc/net/tcp`` sockets against ``/proc/<pid>/fd``) and named, not fought over.

Workers are not here: they outlive the service on purpose (server/jobs/executor.py).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import sys
import time
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import ClassVar

from server.jobs.executor import process_start_time
from workflows.files import atomic_write_text

logger = logging.getLogger("scrapelab.telemetry")

PROCESS_DIR = "processes"
_LISTEN = "0A"  # a socket's state in /proc/net/tcp: listening
_PR_SET_PDEATHSIG = 1
_DIE_WITH_PARENT = (
    "import ctypes, os, signal, sys\n"
    f"ctypes.CDLL(None, use_errno=True).prctl({_PR_SET_PDEATHSIG}, signal.SIGTERM)\n"
    "if os.getppid() != int(sys.argv[1]):\n"  # the service died before prctl: it would never tell
    "    sys.exit(1)\n"
    "os.execv(sys.argv[2], sys.argv[2:])\n"
)


@dataclass(frozen=True)
class Identity:
    """A process as the kernel knows it: pid and start time are unique together; pids alone are reused."""

    pid: int
    start_time: str
    cmdline: list[str]

    @classmethod
    def of(cls, pid: int) -> Identity | None:
        start = process_start_time(pid)
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")[:-1]
        except OSError:
            return None
        return cls(pid, start, cmdline) if start is not None else None

    def alive(self) -> bool:
        """Whether this very process still runs: the start time decides. (Its command line is no
        test of that: it reads empty while the process exits, before its sockets are closed.)"""
        return process_start_time(self.pid) == self.start_time

    def recognised(self) -> bool:
        """Whether ``pid`` is still this process, running this command."""
        return Identity.of(self.pid) == self

    def describe(self) -> str:
        command = " ".join(self.cmdline)
        return f"pid {self.pid} ({command[:240]}{'…' if len(command) > 240 else ''})"


def die_with_parent(command: list[str]) -> list[str]:
    """``command``, to be ended (SIGTERM) by Linux when the thread that starts it ends.

    .. warning:: The kernel watches the parent *thread*, not the process: start it only from a
       thread that lives as long as the service (its main thread; the lifespan's), never from a
       request's worker thread, which an idle pool ends (anyio's, after 10 s).
    """
    if not sys.platform.startswith("linux"):
        return command
    return [sys.executable, "-c", _DIE_WITH_PARENT, str(os.getpid()), *command]


class ProcessRecords:
    """The pid files of the processes one set of viewers started, in ``directory``.

    Records made by another live service process on the same data directory are not ours to end,
    nor are those of another set of viewers in this very process (two apps in one test) while it
    is open: each set signs its records with a token of its own.
    """

    _open: ClassVar[set[str]] = set()

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.token = uuid.uuid4().hex

    def open(self) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        ProcessRecords._open.add(self.token)

    def close(self) -> None:
        ProcessRecords._open.discard(self.token)

    def record(self, name: str, pid: int, command: list[str]) -> None:
        """Write the pid file ``name`` for our child ``pid``, which runs ``command``.

        ``Popen`` returns as the child's exec closes its descriptors, a moment before the kernel
        sets the new command line (it reads empty meanwhile): wait for it, or a next start would
        not recognise the process by its record and leave it running.
        """
        me, child = Identity.of(os.getpid()), _running(pid, command)
        if me is None or child is None:
            return
        record = {"name": name, "process": asdict(child), "owner": asdict(me), "token": self.token}
        try:
            atomic_write_text(self._path(name), json.dumps(record))
        except OSError as err:  # it still ends with the service; only a crash's leftover goes unfound
            logger.warning("no pid file for %s (%s): a next start could not end it", child.describe(), err)

    def forget(self, name: str) -> None:
        self._path(name).unlink(missing_ok=True)

    def _path(self, name: str) -> Path:
        return self.directory / f"{name}.{self.token}.json"

    def end_left_over(self) -> list[str]:
        """End each recorded process whose owner is gone (an earlier life of the service, killed),
        forget those that have ended; what it did, in words, for the log."""
        done = []
        for path in sorted(self.directory.glob("*.json")):
            found = _read(path)
            if found is None:
                path.unlink(missing_ok=True)
                continue
            name, process, owner, token = found
            if self._owned_elsewhere(owner, token):
                continue
            if process.recognised():
                ended = terminate(process)
                done.append(
                    f"{'ended' if ended else 'could not end'} {name}, {process.describe()}, "
                    "left running by an earlier life of the service"
                )
            path.unlink(missing_ok=True)
        return done

    def owner_of(self, pid: int) -> Identity | None:
        """The live service process whose record names ``pid``, when it is not these viewers."""
        for path in self.directory.glob("*.json"):
            found = _read(path)
            if found is None:
                continue
            _, process, owner, token = found
            if process.pid == pid and process.recognised() and self._owned_elsewhere(owner, token):
                return owner
        return None

    def _owned_elsewhere(self, owner: Identity, token: str) -> bool:
        if owner.pid == os.getpid():
            return token != self.token and token in ProcessRecords._open
        return owner.recognised()


def _running(pid: int, command: list[str], timeout_s: float = 5.0) -> Identity | None:
    """``pid`` once its command line reads ``command`` (or as it is after ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    while (found := Identity.of(pid)) is not None and found.cmdline != command and time.monotonic() < deadline:
        time.sleep(0.005)
    return found


def _read(path: Path) -> tuple[str, Identity, Identity, str] | None:
    """A pid file's name, process, owner and token; None if it cannot be read."""
    try:
        data = json.loads(path.read_text())
        return str(data["name"]), Identity(**data["process"]), Identity(**data["owner"]), str(data["token"])
    except (OSError, ValueError, TypeError, KeyError):
        return None


def terminate(process: Identity, grace_s: float = 5.0) -> bool:
    """SIGTERM (and SIGCONT: a stopped process must run to die), then SIGKILL after ``grace_s``;
    its whole group when it leads one. Whether it has gone."""
    group = _leads_group(process.pid)
    for sig in (signal.SIGTERM, signal.SIGCONT):
        _signal(process.pid, sig, group)
    if _gone_within(process, grace_s):
        return True
    _signal(process.pid, signal.SIGKILL, group)
    return _gone_within(process, grace_s)


def _leads_group(pid: int) -> bool:
    try:
        return os.getpgid(pid) == pid
    except ProcessLookupError:
        return False


def _signal(pid: int, sig: signal.Signals, group: bool) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        if group:
            os.killpg(pid, sig)
        else:
            os.kill(pid, sig)


def _gone_within(process: Identity, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while process.alive():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


# -- who listens on a port ------------------------------------------------------------------------
def listening_sockets(port: int) -> set[str]:
    """The inodes of the TCP sockets (IPv4 and IPv6) listening on ``port``."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 9 and fields[3] == _LISTEN and int(fields[1].rsplit(":", 1)[1], 16) == port:
                inodes.add(fields[9])
    return inodes


def _sockets_of(pid: int) -> set[str]:
    inodes = set()
    with contextlib.suppress(OSError), os.scandir(f"/proc/{pid}/fd") as fds:
        for fd in fds:
            with contextlib.suppress(OSError):
                target = os.readlink(fd.path)
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
    return inodes


def listens(pid: int, port: int) -> bool:
    """Whether process ``pid`` holds a socket listening on ``port``."""
    return bool(listening_sockets(port) & _sockets_of(pid))


def holders(port: int, settle_s: float = 2.0) -> list[Identity] | None:
    """The processes listening on ``port`` ([] when none; None when a socket listens there that no
    process this user may look into holds: another user's). A process that has just ended leaves
    its sockets listening for a moment with no owner: such a socket is given ``settle_s`` to go."""
    deadline = time.monotonic() + settle_s
    while True:
        inodes = listening_sockets(port)
        if not inodes:
            return []
        found = []
        with os.scandir("/proc") as entries:
            for entry in entries:
                if entry.name.isdigit() and _sockets_of(int(entry.name)) & inodes:
                    identity = Identity.of(int(entry.name))
                    if identity is not None:
                        found.append(identity)
        if found or time.monotonic() > deadline:
            return found or None
        time.sleep(0.05)
