"""Rendered responses of the busiest reads (job lists, job records), kept until the job tables change.

A commit of this process (the supervisor and the routes) that flushed a job or an event bumps
``version`` and invalidates everything; ``max_age_s`` bounds the age of the rest: the one value
computed from the clock (a running job's ``duration_s``) and, on a standby service, what the active
one wrote. A hit costs no database query and no serialisation.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Hashable
from typing import Any

from sqlalchemy import event
from sqlalchemy.orm import Session, sessionmaker

from server.models import Job, JobEvent


class ResponseCache:
    def __init__(self, max_age_s: float = 1.0, max_entries: int = 4096) -> None:
        self.max_age_s = max_age_s
        self.max_entries = max_entries
        self.version = 0
        self._entries: dict[Hashable, tuple[int, float, bytes]] = {}
        self._lock = threading.Lock()

    def watch(self, sessions: sessionmaker[Session]) -> None:
        """Invalidate on every commit of ``sessions`` that wrote a job or an event."""

        def after_flush(session: Session, _context: Any) -> None:
            if any(isinstance(obj, Job | JobEvent) for obj in (*session.new, *session.dirty, *session.deleted)):
                session.info["jobs_changed"] = True

        def after_commit(session: Session) -> None:
            if session.info.pop("jobs_changed", False):
                self.invalidate()

        event.listen(sessions, "after_flush", after_flush)
        event.listen(sessions, "after_commit", after_commit)

    def invalidate(self) -> None:
        with self._lock:
            self.version += 1
            self._entries.clear()

    def get_or_render(self, key: Hashable, render: Callable[[], bytes]) -> bytes:
        now = time.monotonic()
        with self._lock:
            version = self.version
            hit = self._entries.get(key)
        if hit is not None and hit[0] == version and now - hit[1] < self.max_age_s:
            return hit[2]
        body = render()
        with self._lock:
            if self.version == version:  # nothing was written meanwhile: the body is current
                if len(self._entries) >= self.max_entries:
                    self._entries.clear()
                self._entries[key] = (version, now, body)
        return body
