"""The supervisor: one thread of the service that launches queued jobs, follows their workers,
records what they report, escalates aborts, and marks the dead as failed.

It is the only writer of a running job's record apart from the abort and reset requests, which
take the same lock. Workers report through their job directory (server/jobs/channel.py); the
supervisor reads it every ``poll_interval_s``.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from server.jobs import channel
from server.jobs.broadcast import ALL_JOBS, Broadcaster
from server.jobs.executor import Executor, ExitStatus, WorkerHandle
from server.jobs.states import ACTIVE, TERMINAL, IllegalTransition, JobState
from server.jobs.store import add_event, transition
from server.models import Job, utcnow
from server.settings import Settings
from server.telemetry import LiveViewers

logger = logging.getLogger("scrapelab.supervisor")

ABORT_ASKED, ABORT_TERM, ABORT_KILL = 1, 2, 3
PROGRESS_WRITE_PERIOD_S = 1.0


class JobNotFound(KeyError):
    pass


class Supervisor:
    def __init__(
        self,
        settings: Settings,
        sessions: sessionmaker[Session],
        executor: Executor,
        broadcaster: Broadcaster,
        snapshot: Callable[[Job], dict[str, Any]],
        viewers: LiveViewers | None = None,
    ) -> None:
        self.viewers = viewers
        self.settings = settings
        self.sessions = sessions
        self.executor = executor
        self.broadcaster = broadcaster
        self.snapshot = snapshot
        self._handles: dict[str, WorkerHandle] = {}
        self._hung: dict[str, str] = {}
        self._offsets: dict[str, int] = {}  # read positions in messages.jsonl, ahead of the stored ones
        self._progress: dict[str, dict[str, Any]] = {}
        self._written: dict[str, float] = {}
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    # -- life ---------------------------------------------------------------------------------
    def start(self) -> None:
        self.recover()
        self._thread = threading.Thread(target=self._loop, name="supervisor", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop supervising. Workers keep running; the next service start re-attaches to them."""
        self._stopping.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)

    def wake(self) -> None:
        self._wake.set()

    @property
    def running_jobs(self) -> int:
        return len(self._handles)

    def recover(self) -> None:
        """Jobs left running by an earlier life of the service: re-attach, or record how they ended."""
        with self._lock, self.sessions() as session:
            active = session.scalars(select(Job).where(Job.state.in_([s.value for s in ACTIVE]))).all()
            for job in active:
                self._drain(session, job)
                handle = self.executor.attach(job.worker_id, Path(job.run_dir)) if job.worker_id else None
                if handle is not None:
                    self._handles[job.id] = handle
                    add_event(
                        session, job, "reattached", f"service restarted: re-attached to worker {handle.worker_id}"
                    )
                    logger.info("re-attached job %s (worker %s)", job.id, handle.worker_id)
                else:
                    self._drain(session, job, final=True)
                    self._finish(session, job, ExitStatus(code=None, known=False), after_restart=True)
            session.commit()

    def _loop(self) -> None:
        while not self._stopping.is_set():
            try:
                self.tick()
            except Exception:  # keep supervising: one bad record must not orphan every job
                logger.exception("supervisor tick failed")
            self._wake.wait(self.settings.poll_interval_s)
            self._wake.clear()

    def tick(self) -> None:
        with self._lock, self.sessions() as session:
            changed: list[Job] = []
            for job_id, handle in list(self._handles.items()):
                job = session.get(Job, job_id)
                if job is None:
                    continue
                before = job.updated_at
                self._drain(session, job)
                status = handle.poll()
                if status is not None:
                    self._drain(session, job, final=True)
                    self._finish(session, job, status)
                    del self._handles[job_id]
                else:
                    self._escalate_abort(session, job, handle)
                    self._check_heartbeat(session, job, handle)
                if job.updated_at != before:
                    changed.append(job)
            changed += self._launch_queued(session)
            session.commit()
            for job in changed:
                self._publish_job(job)

    # -- requests from the API ----------------------------------------------------------------
    def abort(self, job_id: str, by: str) -> Job:
        with self._lock, self.sessions() as session:
            job = self._get(session, job_id)
            state = JobState(job.state)
            if state in TERMINAL:
                raise IllegalTransition(f"job {job_id} has already ended ({state.value}): nothing to abort")
            if state is JobState.queued:
                transition(session, job, JobState.aborted, f"aborted by {by} before it started", by=by)
            elif job.abort_requested_at is None:
                job.abort_requested_at, job.abort_requested_by = utcnow(), by
                add_event(session, job, "abort_requested", f"abort requested by {by}", by=by)
                run_dir = Path(job.run_dir)
                if job.kind == "scrape":
                    channel.send_command(run_dir, "abort", by)
                    job.abort_stage = ABORT_ASKED
                elif job.kind == "train":
                    (run_dir / "STOP").touch()  # the training loop checks it every step
                    job.abort_stage = ABORT_ASKED
                else:  # an evaluation's cooperative stop is SIGTERM
                    self._signal(session, job, signal.SIGTERM)
                    job.abort_stage = ABORT_TERM
            session.commit()
            self._publish_job(job)
            self.wake()
            return job

    def reset(self, job_id: str, by: str) -> Job:
        with self._lock, self.sessions() as session:
            job = self._get(session, job_id)
            if job.state != JobState.needs_attention.value:
                raise IllegalTransition(
                    f"job {job_id} is {job.state}: reset is for a scraping run that needs attention "
                    "(a stuck scraper), after the operator freed it"
                )
            if job.abort_requested_at is not None:
                raise IllegalTransition(f"job {job_id} is being aborted: it cannot be reset")
            channel.send_command(Path(job.run_dir), "reset", by)
            add_event(session, job, "reset_requested", f"{by} freed the scraper and asked to resume", by=by)
            session.commit()
            self._publish_job(job)
            return job

    # -- internals ----------------------------------------------------------------------------
    def _get(self, session: Session, job_id: str) -> Job:
        job = session.get(Job, job_id)
        if job is None:
            raise JobNotFound(job_id)
        return job

    def _publish_job(self, job: Job) -> None:
        item = {"type": "job", "job": self.snapshot(job)}
        self.broadcaster.publish(job.id, item)
        self.broadcaster.publish(ALL_JOBS, item)

    def _launch_queued(self, session: Session) -> list[Job]:
        free = self.settings.max_concurrent_jobs - len(self._handles)
        if free <= 0 or self._stopping.is_set():
            return []
        query = select(Job).where(Job.state == JobState.queued.value).order_by(Job.created_at, Job.id).limit(free)
        threads = max(1, (os.cpu_count() or 1) // self.settings.max_concurrent_jobs)
        env = {
            "SCRAPELAB_TORCH_THREADS": str(threads),
            "OMP_NUM_THREADS": str(threads),
            "SCRAPELAB_WORKER_NICE": str(self.settings.worker_nice),
        }
        launched = list(session.scalars(query).all())
        for job in launched:
            job_env = {**env, **(self.viewers.worker_env(job) if self.viewers else {})}
            try:
                handle = self.executor.launch(job.id, Path(job.run_dir), job_env)
            except OSError as err:
                transition(session, job, JobState.failed, f"the worker could not be started: {err}")
                continue
            self._handles[job.id] = handle
            job.worker_id, job.executor, job.heartbeat_at = handle.worker_id, self.executor.name, utcnow()
            transition(session, job, JobState.running, f"worker {handle.worker_id} started")
        return launched

    def _drain(self, session: Session, job: Job, final: bool = False) -> None:
        """Apply the worker's new messages and pass them on to stream subscribers.

        Events and state changes are written at once (with the read position, so that a restarted
        service applies none twice). Progress and the read position alone are written at most every
        ``PROGRESS_WRITE_PERIOD_S``: subscribers see every message live anyway, and a re-read of
        progress or telemetry after a restart changes nothing.
        """
        offset = self._offsets.get(job.id, job.messages_offset)
        messages, offset = channel.read_messages(Path(job.run_dir), offset)
        self._offsets[job.id] = offset
        progress = self._progress.setdefault(job.id, dict(job.progress or {}))
        important = final
        for msg in messages:
            kind = msg.get("type")
            if kind == "progress":
                progress.update({k: v for k, v in msg.items() if k not in ("v", "type")})
            elif kind == "state":
                progress.update(run_state=str(msg.get("state", "")), run_reason=str(msg.get("reason", "")))
                self._apply(session, job, msg)
                important = True
            elif kind in ("event", "result"):
                self._apply(session, job, msg)
                important = True
            self.broadcaster.publish(job.id, msg)
        now = time.monotonic()
        if important or now - self._written.get(job.id, float("-inf")) >= PROGRESS_WRITE_PERIOD_S:
            self._written[job.id] = now
            if progress != job.progress:
                job.progress = dict(progress)
                job.updated_at = time.time()
            if offset != job.messages_offset:
                job.messages_offset = offset
        if important:
            job.updated_at = time.time()
        if final:
            for table in (self._offsets, self._progress, self._written):
                table.pop(job.id, None)

    def _apply(self, session: Session, job: Job, msg: dict[str, Any]) -> None:
        kind = msg.get("type")
        if kind == "state":
            run_state = str(msg.get("state", ""))
            try:
                if run_state == JobState.needs_attention.value and job.state == JobState.running.value:
                    transition(session, job, JobState.needs_attention, str(msg.get("reason", "")))
                elif run_state not in {s.value for s in TERMINAL} and job.state == JobState.needs_attention.value:
                    transition(session, job, JobState.running, f"resumed: {run_state}")
            except IllegalTransition:
                pass  # a late message after the job's end changes nothing
        elif kind == "event":
            data = {k: v for k, v in msg.items() if k not in ("v", "type", "t", "kind", "message", "by")}
            add_event(session, job, str(msg.get("kind", "event")), str(msg.get("message", "")), msg.get("by"), data)
        elif kind == "result" and "state" in msg:
            job.result = msg.get("summary")

    def _finish(self, session: Session, job: Job, status: ExitStatus, after_restart: bool = False) -> None:
        run_dir = Path(job.run_dir)
        record = channel.read_exit(run_dir)
        job.exit_code = status.code
        if record is not None:
            state, reason = JobState(record["state"]), str(record["reason"])
            if record.get("result") is not None:
                job.result = record["result"]
        elif job.id in self._hung:
            state, reason = JobState.failed, self._hung.pop(job.id)
        elif job.abort_requested_at is not None:
            state, reason = JobState.aborted, f"aborted by {job.abort_requested_by} ({status.describe()})"
        elif after_restart:
            state = JobState.failed
            reason = "the worker ended while the service was down and left no exit record (killed?)"
        else:
            state, reason = JobState.failed, f"the worker died ({status.describe()}) without finishing"
            tail = _log_tail(run_dir / channel.LOG)
            if tail:
                reason += f"; last output: {tail}"
        transition(session, job, state, reason)
        logger.info("job %s %s: %s", job.id, state.value, reason)

    def _signal(self, session: Session, job: Job, sig: signal.Signals) -> None:
        handle = self._handles.get(job.id)
        if handle is not None:
            handle.send_signal(sig)
            add_event(session, job, "signal", f"{sig.name} sent to the worker's process group")

    def _escalate_abort(self, session: Session, job: Job, handle: WorkerHandle) -> None:
        if job.abort_requested_at is None or job.abort_stage >= ABORT_KILL:
            return
        waited = _seconds_since(job.abort_requested_at)
        grace, kill = self.settings.abort_grace_s, self.settings.kill_grace_s
        if job.abort_stage == ABORT_ASKED and waited > grace:
            self._signal(session, job, signal.SIGTERM)
            job.abort_stage = ABORT_TERM
        elif job.abort_stage == ABORT_TERM and waited > grace + kill:
            self._signal(session, job, signal.SIGKILL)
            job.abort_stage = ABORT_KILL

    def _check_heartbeat(self, session: Session, job: Job, handle: WorkerHandle) -> None:
        age = channel.heartbeat_age(Path(job.run_dir))
        if age is None:  # not yet written: count from the launch
            age = _seconds_since(job.started_at) if job.started_at else 0.0
        else:
            beat = time.time() - age
            if job.heartbeat_at is None or beat - job.heartbeat_at.timestamp() > 5.0:
                job.heartbeat_at = datetime.fromtimestamp(beat, tz=utcnow().tzinfo)
        if age > self.settings.heartbeat_timeout_s and job.id not in self._hung:
            self._hung[job.id] = f"the worker stopped responding (no heartbeat for {age:.0f} s): killed"
            self._signal(session, job, signal.SIGKILL)


def _seconds_since(moment: datetime) -> float:
    return (utcnow() - moment).total_seconds()


def _log_tail(path: Path, limit: int = 300) -> str:
    try:
        with open(path, "rb") as handle:
            handle.seek(0, os.SEEK_END)
            size = handle.tell()
            handle.seek(max(0, size - 4096))
            lines = [line for line in handle.read().decode(errors="replace").splitlines() if line.strip()]
    except FileNotFoundError:
        return ""
    return lines[-1][-limit:] if lines else ""
