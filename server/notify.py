"""Notifications outside the browser: one message per run that needs attention or fails, through
Apprise (``SCRAPELAB_NOTIFY_URLS``: e-mail, ntfy, Matrix, Teams, Slack, a JSON webhook, ...).

The trigger is the store's own record: ``transition()`` writes one ``state`` event per change of
state, and :meth:`Notifier.watch` turns each committed one into ``needs_attention`` or ``failed``
into a notice, so whichever writer made the change (the supervisor, a failed launch) the run is
announced once, and never for a change that was rolled back.

Sending never holds up the writer: a notice is queued (bounded; beyond it one is dropped and
counted) and sent by a thread per URL, each try under a short timeout, retried with a doubling
backoff. What fails is logged once per distinct error and shown in ``/api/health``; a URL is only
ever shown as its scheme, host and port (``json://127.0.0.1:8123``), and every other part of it
(a password, a path token, a ``+Header=``, ``-param=``, ``:field=`` or query value) is masked in
what Apprise or a plugin says.
"""

from __future__ import annotations

import contextlib
import contextvars
import heapq
import itertools
import logging
import re
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any
from urllib.parse import unquote, unquote_plus

from sqlalchemy import event
from sqlalchemy.orm import Session, sessionmaker

from server.models import Job, JobEvent

if TYPE_CHECKING:
    import apprise

logger = logging.getLogger("scrapelab.notify")

NOTIFY_STATES = {"needs_attention": "needs attention", "failed": "failed"}
QUEUE_LIMIT = 200  # deliveries waiting (new and retries): beyond it a notice is dropped, and counted
_URL_PARTS = re.compile(r"[/:@?&=,#;+\s]+")
_MASK = "****"


@dataclass(frozen=True)
class NotifyTarget:
    """One notification URL: the URL itself (a secret: never logged nor shown), how it is shown
    (scheme, host and port only) and every other part of it, masked wherever it is quoted."""

    url: str = field(repr=False)
    shown: str
    secrets: tuple[str, ...] = field(repr=False)

    def mask(self, text: str) -> str:
        """``text`` with every secret of this URL replaced by ``****``."""
        for secret in self.secrets:
            text = text.replace(secret, _MASK)
        return text


def parse_targets(text: str, timeout_s: float) -> list[NotifyTarget]:
    """The URLs of ``SCRAPELAB_NOTIFY_URLS`` (commas or spaces between them), each one Apprise can
    send to; ValueError naming the entry (by position and scheme, never its secrets) otherwise."""
    import apprise

    targets = []
    for index, url in enumerate((part for part in re.split(r"[\s,]+", text.strip()) if part), start=1):
        with _apprise_quiet():  # what it says quotes the URL: a secret
            plugin = apprise.Apprise.instantiate(url)
        if plugin is None:
            scheme = url.split("://", 1)[0] if "://" in url else ""
            what = f"check it (scheme {scheme}://)" if scheme else "it has no scheme://"
            raise ValueError(
                f"SCRAPELAB_NOTIFY_URLS entry {index} is not a URL Apprise can send to: {what}; see "
                "https://github.com/caronc/apprise/wiki for each service's URL (e.g. ntfy://ntfy.sh/<topic>, "
                "json://host:port/path, mailto://user:password@example.org)"
            )
        shown = shown_form(str(plugin.url(privacy=True)))
        targets.append(NotifyTarget(url=url, shown=shown, secrets=_secrets_of(url, shown)))
    return targets


def shown_form(private_url: str) -> str:
    """``scheme://host:port`` of an Apprise URL's privacy form: no user, password, path or arguments
    (Apprise's privacy form keeps ``+Header=``, ``-param=``, ``:field=`` values and path tokens in
    clear), and its host as that form gives it (Apprise shortens a host that is a token)."""
    scheme, _, rest = private_url.partition("://")
    netloc = re.split(r"[/?#]", rest, maxsplit=1)[0].rpartition("@")[2]
    return f"{scheme}://{netloc}"


def _secrets_of(url: str, shown: str) -> tuple[str, ...]:
    """Every part of ``url`` not in its shown form, as given and percent-decoded (how a plugin may
    quote it), the whole URL first; the longest first, so that no part of one is left in clear."""
    forms = {url, unquote(url), unquote_plus(url)}
    parts = {part for form in forms for part in _URL_PARTS.split(form)}
    parts |= {unquote(part) for part in parts} | {unquote_plus(part) for part in parts}
    hidden = {part for part in forms | parts if len(part) >= 3 and part not in shown}
    return tuple(sorted(hidden, key=len, reverse=True))


@dataclass(frozen=True)
class Notice:
    """What one notification says: a title, a body with the run, the reason and the link."""

    job_id: str
    state: str
    title: str
    body: str


def notice_for(job: Job, state: str, reason: str, dashboard_url: str) -> Notice:
    label = f"{job.name!r}" if job.name else f"{job.kind} job {job.id}"
    about = ", ".join(
        part for part in (f"{job.kind} job {job.id}", f"sample {job.sample}" if job.sample else "") if part
    )
    link = f"{dashboard_url}/#/jobs/{job.id}"
    what = NOTIFY_STATES[state]
    body = f"Run {label} ({about}) {what}: {reason or 'no reason given'}\nOpen it: {link}"
    return Notice(job_id=job.id, state=state, title=f"scrapelab: {label} {what}", body=body)


@dataclass
class _Delivery:
    notice: Notice
    target: int  # index into the targets
    attempt: int = 0


class Notifier:
    def __init__(
        self,
        targets: list[NotifyTarget],
        dashboard_url: str,
        timeout_s: float = 5.0,
        retries: int = 3,
        backoff_s: float = 2.0,
        queue_limit: int = QUEUE_LIMIT,
    ) -> None:
        self.targets = targets
        self.dashboard_url = dashboard_url
        self.timeout_s = timeout_s
        self.retries = retries
        self.backoff_s = backoff_s
        self.queue_limit = queue_limit
        self.sent = 0
        self.failed = 0  # deliveries given up (every try failed) or dropped (the queue was full)
        self.last_error: str | None = None
        self.last_error_at: datetime | None = None
        self._failing: set[int] = set()  # targets whose last try failed
        self._logged: set[str] = set()
        # Per URL: what waits (due time, order, delivery) and whether a try is under way. Each URL has
        # a thread of its own, so one that never answers holds up no other.
        self._heaps: list[list[tuple[float, int, _Delivery]]] = [[] for _ in targets]
        self._in_flight = [0 for _ in targets]
        self._order = itertools.count()
        self._cond = threading.Condition()
        self._stopping = False
        self._threads: list[threading.Thread] = []
        self._senders: dict[int, apprise.Apprise] = {}

    # -- life ---------------------------------------------------------------------------------
    def start(self) -> None:
        if self._threads:
            return
        for index in range(len(self.targets)):
            thread = threading.Thread(target=self._run, args=(index,), name=f"notifier-{index}", daemon=True)
            thread.start()
            self._threads.append(thread)

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop sending; what is still waiting is logged as lost (a try in flight may end on its own)."""
        with self._cond:
            self._stopping = True
            waiting = self._pending()
            self._cond.notify_all()
        deadline = time.monotonic() + timeout_s
        for thread in self._threads:
            thread.join(timeout=max(deadline - time.monotonic(), 0.01))
        if waiting:
            logger.warning("%d notification(s) not sent: the service stopped", waiting)

    def watch(self, sessions: sessionmaker[Session]) -> None:
        """Send a notice for each committed change of a job to needs_attention or failed."""
        if not self.targets:
            return

        def after_flush(session: Session, _context: Any) -> None:
            jobs = {obj.id: obj for obj in (*session.new, *session.dirty) if isinstance(obj, Job)}
            for obj in session.new:
                if not isinstance(obj, JobEvent) or obj.kind != "state":
                    continue
                state = (obj.data or {}).get("to")
                job = jobs.get(obj.job_id)
                if state in NOTIFY_STATES and job is not None:
                    notice = notice_for(job, state, obj.message, self.dashboard_url)
                    session.info.setdefault("notices", []).append(notice)

        def after_commit(session: Session) -> None:
            for notice in session.info.pop("notices", []):
                self.send(notice)

        def after_rollback(session: Session) -> None:
            session.info.pop("notices", None)

        event.listen(sessions, "after_flush", after_flush)
        event.listen(sessions, "after_commit", after_commit)
        event.listen(sessions, "after_rollback", after_rollback)

    # -- sending ------------------------------------------------------------------------------
    def send(self, notice: Notice) -> None:
        """Queue ``notice`` for every target; returns at once."""
        now = time.monotonic()
        for index in range(len(self.targets)):
            with self._cond:
                if len(self._heaps[index]) + self._in_flight[index] >= self.queue_limit:
                    self.failed += 1
                    self._note_error(
                        index,
                        f"the notification queue is full ({self.queue_limit} waiting): the notice of job "
                        f"{notice.job_id} ({notice.state}) was dropped",
                    )
                    continue
                heapq.heappush(self._heaps[index], (now, next(self._order), _Delivery(notice, index)))
                self._cond.notify_all()

    def _run(self, index: int) -> None:
        heap = self._heaps[index]
        while True:
            with self._cond:
                while not self._stopping and (not heap or heap[0][0] > time.monotonic()):
                    self._cond.wait(timeout=(heap[0][0] - time.monotonic()) if heap else None)
                if self._stopping:
                    return
                _, _, delivery = heapq.heappop(heap)
                self._in_flight[index] += 1
            try:
                error = self._try(delivery)
            finally:
                with self._cond:
                    self._in_flight[index] -= 1
            self._settle(delivery, error)

    def _try(self, delivery: _Delivery) -> str | None:
        """One try; None when it was delivered, else why not (masked)."""
        import apprise

        target = self.targets[delivery.target]
        delivery.attempt += 1
        with _apprise_quiet() as said:
            try:
                sender = self._senders.get(delivery.target)
                if sender is None:
                    sender = self._senders[delivery.target] = _sender(target, self.timeout_s)
                kind = apprise.NotifyType.FAILURE if delivery.notice.state == "failed" else apprise.NotifyType.WARNING
                ok = bool(sender.notify(body=delivery.notice.body, title=delivery.notice.title, notify_type=kind))
            except Exception as err:  # a plugin's bug must not end the thread
                return target.mask(f"{type(err).__name__}: {err}")
        if ok:
            return None
        return target.mask(_first(said) or "Apprise reported a failure without saying why")

    def _settle(self, delivery: _Delivery, error: str | None) -> None:
        target = self.targets[delivery.target]
        if error is None:
            with self._cond:
                self.sent += 1
                recovered = delivery.target in self._failing
                self._failing.discard(delivery.target)
            if recovered:
                logger.info("notifications to %s are delivered again", target.shown)
            return
        tries = self.retries + 1
        if delivery.attempt < tries:
            wait = self.backoff_s * 2 ** (delivery.attempt - 1)
            with self._cond:
                heapq.heappush(self._heaps[delivery.target], (time.monotonic() + wait, next(self._order), delivery))
                self._cond.notify_all()
            self._note_error(delivery.target, f"{error} (try {delivery.attempt} of {tries}, retrying)", key=error)
        else:
            with self._cond:
                self.failed += 1
            self._note_error(
                delivery.target,
                f"{error} (all {tries} tries failed: the notice of job {delivery.notice.job_id} "
                f"({delivery.notice.state}) is lost)",
                key=error,
            )

    def _note_error(self, index: int, message: str, key: str | None = None) -> None:
        target = self.targets[index]
        text = f"to {target.shown}: {message}"
        with self._cond:
            self.last_error, self.last_error_at = text, datetime.now(UTC)
            self._failing.add(index)
            marker = f"{index}: {key or message}"
            first = marker not in self._logged and len(self._logged) < 100
            if first:
                self._logged.add(marker)
        # Once per distinct error and URL, not once per try: a dead receiver must not flood the log.
        if first:
            logger.warning("a notification failed %s", text)
        else:
            logger.debug("a notification failed %s", text)

    # -- for /api/health ----------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        with self._cond:
            return {
                "configured": len(self.targets),
                "targets": [target.shown for target in self.targets],
                "sent": self.sent,
                "failed": self.failed,
                "pending": self._pending(),
                "last_error": self.last_error,
                "last_error_at": self.last_error_at,
            }

    def _pending(self) -> int:
        return sum(len(heap) for heap in self._heaps) + sum(self._in_flight)

    @property
    def problem(self) -> str | None:
        """In words, when a URL's last try failed."""
        with self._cond:
            if not self._failing or self.last_error is None:
                return None
            return f"notifications fail: {self.last_error}; check SCRAPELAB_NOTIFY_URLS and the receiving service"


def _sender(target: NotifyTarget, timeout_s: float) -> apprise.Apprise:
    import apprise

    sender = apprise.Apprise()
    plugin = apprise.Apprise.instantiate(target.url)
    if plugin is None:  # parse_targets accepted it at start-up
        raise ValueError(f"{target.shown} is no longer a URL Apprise can send to")
    # One try's limit, unless the URL sets its own (Apprise's cto= and rto=).
    if "cto=" not in target.url:
        plugin.socket_connect_timeout = timeout_s
    if "rto=" not in target.url:
        plugin.socket_read_timeout = timeout_s
    sender.add(plugin)
    return sender


def _first(lines: list[str]) -> str:
    return lines[0][:300] if lines else ""


class _AppriseLogs(logging.Filter):
    """Apprise's records while this module sends: what a sending is warned of goes to its list (for
    the caller to log once, masked), and none of them, payloads and URLs among them, reaches the
    service's log meanwhile. A sending's list is a context variable: Apprise runs a service's call
    on a pool thread of its own, with a copy of the caller's context."""

    def __init__(self) -> None:
        super().__init__()
        self.active = 0  # sendings under way, on any thread
        self.lock = threading.Lock()

    def filter(self, record: logging.LogRecord) -> bool:
        said = _SAID.get()
        if said is None:
            with self.lock:
                return self.active == 0
        if record.levelno >= logging.WARNING:
            said.append(record.getMessage())
        return False


class _SendingLogs(logging.Filter):
    """The HTTP library's records made for a sending, kept out of the log: urllib3 logs each
    request's path and query (a URL's secrets) at DEBUG. Others' records pass."""

    def filter(self, record: logging.LogRecord) -> bool:
        return _SAID.get() is None


_SAID: contextvars.ContextVar[list[str] | None] = contextvars.ContextVar("scrapelab_notify_said", default=None)
_APPRISE_LOGS = _AppriseLogs()
logging.getLogger("apprise").addFilter(_APPRISE_LOGS)
# A logger's filters see only the records made on that logger itself, not its children's: by name.
_HTTP_LOGGERS = (
    "urllib3.connectionpool",
    "urllib3.connection",
    "urllib3.response",
    "urllib3.poolmanager",
    "urllib3.util.retry",
)
for _name in _HTTP_LOGGERS:
    logging.getLogger(_name).addFilter(_SendingLogs())


@contextlib.contextmanager
def _apprise_quiet() -> Iterator[list[str]]:
    """What Apprise warns of meanwhile (on this thread, or on its own for this call); its records,
    and the HTTP library's, kept out of the log."""
    said: list[str] = []
    token = _SAID.set(said)
    with _APPRISE_LOGS.lock:
        _APPRISE_LOGS.active += 1
    try:
        yield said
    finally:
        with _APPRISE_LOGS.lock:
            _APPRISE_LOGS.active -= 1
        _SAID.reset(token)
