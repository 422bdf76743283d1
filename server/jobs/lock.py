"""One active supervisor per store: the lock a service holds while it launches and follows jobs.

- SQLite: an exclusive ``flock`` on ``<database>.lock`` beside the database file. The kernel lets it
  go when the holder's process ends, ``kill -9`` included, so a crashed service never leaves a stale
  lock behind.
- PostgreSQL: a session-level advisory lock on a connection of its own. The server lets it go
  when that connection ends (the holder died, or the network dropped it); the holder checks every
  tick that it still has it, and stops supervising at once when it does not.

A service that cannot take the lock is a hot standby: it serves the API (submissions, reads,
aborts and resets are all database records and job-directory files, which the active supervisor
acts on) and takes over when the lock comes free. Claims of queued jobs are compare-and-set as well
(``Job.version``), so no interleaving of two services launches one job twice even if the lock were
to fail.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import socket
import time
from pathlib import Path
from typing import Protocol

from sqlalchemy import Connection, Engine, text
from sqlalchemy.engine import make_url

logger = logging.getLogger("scrapelab.lock")

# pg_try_advisory_lock's key: "scrapelab" in ASCII, read as a number; one lock per database.
ADVISORY_KEY = 0x736372617065


class StoreLock(Protocol):
    def try_acquire(self) -> bool:
        """Take the lock if it is free (never waits)."""
        ...

    def still_held(self) -> bool:
        """Whether this service still holds it (False: stop supervising now)."""
        ...

    def holder(self) -> str:
        """Who holds it, in words, for a standby's health and log."""
        ...

    def release(self) -> None: ...


def describe_self(port: int | None = None) -> str:
    where = f"{socket.gethostname()}:{port}" if port else socket.gethostname()
    return f"scrapelab pid {os.getpid()} on {where}"


class FileLock:
    """``flock`` on a file beside the SQLite database; the file also says who holds it."""

    def __init__(self, path: Path, me: str) -> None:
        self.path = path
        self.me = me
        self._fd: int | None = None

    def try_acquire(self) -> bool:
        if self._fd is not None:
            return True
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        with contextlib.suppress(OSError):  # who holds it is news for a standby, not a condition
            record = json.dumps({"holder": self.me, "since": time.time()}).encode()
            os.ftruncate(fd, 0)
            os.pwrite(fd, record, 0)
        self._fd = fd
        return True

    def still_held(self) -> bool:
        return self._fd is not None

    def holder(self) -> str:
        try:
            return str(json.loads(self.path.read_text())["holder"])
        except (OSError, ValueError, KeyError, TypeError):
            return "another scrapelab service"

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)  # closing the descriptor releases the flock


class AdvisoryLock:
    """A PostgreSQL session-level advisory lock on a connection kept for this purpose alone."""

    def __init__(self, engine: Engine, me: str) -> None:
        self.engine = engine
        self.me = me
        self._connection: Connection | None = None

    def try_acquire(self) -> bool:
        if self._connection is not None:
            return self.still_held()
        connection = self.engine.connect()
        try:
            connection.execute(text("SELECT set_config('application_name', :me, false)"), {"me": self.me[:63]})
            got = bool(connection.execute(text("SELECT pg_try_advisory_lock(:key)"), {"key": ADVISORY_KEY}).scalar())
            connection.commit()
        except Exception:
            connection.close()
            raise
        if not got:
            connection.close()
            return False
        self._connection = connection
        return True

    def still_held(self) -> bool:
        if self._connection is None:
            return False
        try:
            held = self._connection.execute(
                text(
                    "SELECT count(*) FROM pg_locks WHERE locktype = 'advisory' AND pid = pg_backend_pid() "
                    "AND granted AND ((classid::bigint << 32) | objid::bigint) = :key"
                ),
                {"key": ADVISORY_KEY},
            ).scalar()
            self._connection.commit()
        except Exception as err:  # the connection is gone: so is the lock
            logger.warning("lost the connection that holds the supervisor lock: %s", str(err).splitlines()[0][:200])
            self._drop()
            return False
        if not held:
            self._drop()
        return bool(held)

    def holder(self) -> str:
        try:
            with self.engine.connect() as connection:
                name = connection.execute(
                    text(
                        "SELECT a.application_name FROM pg_locks l JOIN pg_stat_activity a ON a.pid = l.pid "
                        "WHERE l.locktype = 'advisory' AND l.granted "
                        "AND ((l.classid::bigint << 32) | l.objid::bigint) = :key"
                    ),
                    {"key": ADVISORY_KEY},
                ).scalar()
        except Exception:
            return "another scrapelab service"
        return str(name or "another scrapelab service")

    def release(self) -> None:
        if self._connection is None:
            return
        with contextlib.suppress(Exception):
            self._connection.execute(text("SELECT pg_advisory_unlock(:key)"), {"key": ADVISORY_KEY})
            self._connection.commit()
        self._drop()

    def _drop(self) -> None:
        connection, self._connection = self._connection, None
        if connection is not None:
            with contextlib.suppress(Exception):
                connection.close()


class UnsupportedStore(RuntimeError):
    """A database for which scrapelab has no single-supervisor lock."""


def store_lock(engine: Engine, me: str) -> StoreLock:
    url = make_url(str(engine.url))
    if url.get_backend_name() == "sqlite":
        database = url.database or ""
        if not database or database == ":memory:":
            raise UnsupportedStore("an in-memory SQLite database cannot be shared: give it a file")
        return FileLock(Path(database).with_name(Path(database).name + ".lock"), me)
    if url.get_backend_name() == "postgresql":
        return AdvisoryLock(engine, me)
    raise UnsupportedStore(
        f"scrapelab keeps one supervisor per store with a file lock (SQLite) or an advisory lock "
        f"(PostgreSQL); {url.get_backend_name()} has neither here: use SQLite or PostgreSQL"
    )
