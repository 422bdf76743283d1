"""The supervisor: one thread of the service that launches queued jobs, follows their workers,
records what they report, escalates aborts, and marks the dead as failed.

Three rules keep it from losing a job or starting one twice:

- **The store is the truth, and it is written first.** Each job is handled in a transaction of its
  own; what the supervisor keeps in memory about it (read positions, progress, the worker's handle)
  changes only once that transaction has committed. A commit that fails (a full disk, a dropped
  database connection) changes nothing: the next tick, after a backoff, reads the same worker
  messages and exit record again and finishes what the failed one could not. ``/api/health`` says
  ``degraded`` with the reason meanwhile.
- **One job's trouble is its own.** A record that cannot be handled is logged (once, then every
  minute) and shown in ``/api/health``; the other jobs go on.
- **One active supervisor per store** (server/jobs/lock.py), and every change of a job row is a
  compare-and-set (``Job.version``): of two writers, one wins and the other re-reads. A service
  that cannot take the lock stands by, serving the API, and takes over when the lock comes free.
- **One job per robot** (server/jobs/leases.py): a job for a robot is claimed together with the
  robot's lease, a compare-and-set too, and holds it until its worker's exit is recorded; until
  then the next job for that robot stays queued and says what it waits for.

Requests from the API (abort, reset) are records in the store and commands through the job's
transport (transport.py: today the files of its directory), never calls into this thread's memory,
so a standby service serves them as well as the active one. What the service around it provides
(the live viewer's address for a worker, the check of a finished job's recording) is given to it.
"""

from __future__ import annotations

import logging
import os
import re
import signal
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy import event, select
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.orm.exc import StaleDataError

from server.jobs import channel, leases
from server.jobs.broadcast import ALL_JOBS, Broadcaster
from server.jobs.executor import Executor, ExecutorUnavailable, ExitStatus, KeepsHosts, WorkerHandle
from server.jobs.lock import StoreLock
from server.jobs.states import ACTIVE, TERMINAL, IllegalTransition, JobState
from server.jobs.store import add_event, change_details, transition
from server.jobs.transport import Transport
from server.models import Job, RobotLease, utcnow
from server.settings import Settings
from workflows.messages import (
    Command,
    CommandName,
    EventMessage,
    Message,
    ProgressMessage,
    ResultMessage,
    StateMessage,
    parse_message,
    to_wire,
)

logger = logging.getLogger("scrapelab.supervisor")
_ENDS = "scrapelab.job_ends"  # a session's jobs ended in its transaction: (id, state, reason)


def _log_committed_ends(session: Session) -> None:
    for job_id, state, reason in session.info.pop(_ENDS, ()):
        logger.info("job %s %s: %s", job_id, state, reason)


def _forget_ends(session: Session) -> None:
    session.info.pop(_ENDS, None)


ABORT_NONE, ABORT_ASKED, ABORT_TERM, ABORT_KILL = 0, 1, 2, 3
PROGRESS_WRITE_PERIOD_S = 1.0
# A reset holds off other operator actions until the run says it resumed, or this long at most.
RESET_PENDING_S = 10.0
# A worker that reported its end may take this long to close its viewers, then it is stopped.
LINGER_S = 30.0
STANDBY_POLL_S = 1.0
UPKEEP_PERIOD_S = 10.0
LOCK_CHECK_S = 1.0
MAX_BACKOFF_S = 5.0
ERROR_LOG_PERIOD_S = 60.0
HOST_SWEEP_S = 30.0  # how often hosts left behind by ended jobs are looked for (KeepsHosts executors)
REATTACH_RETRY_S = 10.0  # a job not re-attached (its executor did not answer) is tried again this often
OPERATOR_TRIES = 8
MAX_WAITING_REASONS = 500  # queued robot jobs whose waiting reason is kept current, oldest first


class JobNotFound(KeyError):
    pass


class StoreUnavailable(RuntimeError):
    """The store (or the job's directory) refused a write an operator asked for: HTTP 503."""


@dataclass
class _Drained:
    """What a read of the worker's messages would change, applied to memory after the commit."""

    messages: list[dict[str, Any]]
    offset: int
    progress: dict[str, Any]
    written: float | None  # when progress was last stored, if this read stores it


@dataclass
class _JobTrouble:
    message: str
    since: float
    logged: float


@dataclass
class _NeverStarted:
    """The handle of a claimed job whose worker could not be started: it is over at once."""

    worker_id: str = ""
    reason: str = ""

    def poll(self) -> ExitStatus | None:
        return ExitStatus(code=None, known=False)

    def send_signal(self, sig: signal.Signals) -> None:
        return None


@dataclass
class SupervisorHealth:
    role: str  # "active", "standby" or "stopped"
    holder: str | None  # for a standby: who supervises the store
    problems: list[str] = field(default_factory=list)


class Supervisor:
    def __init__(
        self,
        settings: Settings,
        sessions: sessionmaker[Session],
        executor: Executor,
        broadcaster: Broadcaster,
        snapshot: Callable[[Job], dict[str, Any]],
        worker_env: Callable[[Job], dict[str, str]] | None = None,
        lock: StoreLock | None = None,
        me: str = "this service",
        upkeep: Callable[[], None] | None = None,
        check_recording: Callable[[Path], str | None] | None = None,
    ) -> None:
        self.worker_env = worker_env  # what a job's worker is told besides its job (the live viewer's address)
        self.check_recording = check_recording  # a finished job's recording, repaired if cut: a note, or None
        self.settings = settings
        self.sessions = sessions
        # A job's end is logged once, when the transaction that records it commits (a store that
        # refuses writes makes the round try again: it is not logged each time).
        if not event.contains(sessions, "after_commit", _log_committed_ends):  # a supervisor made again
            event.listen(sessions, "after_commit", _log_committed_ends)
            event.listen(sessions, "after_rollback", _forget_ends)
        self.executor = executor
        self.broadcaster = broadcaster
        self.snapshot = snapshot
        self.store_lock = lock
        self.me = me
        self.upkeep = upkeep  # what the leader keeps running besides workers (the live viewer)
        self._upkept = float("-inf")
        self._lock_checked = float("-inf")
        self._active = False
        self._handles: dict[str, WorkerHandle] = {}
        self._hung: dict[str, str] = {}  # why we killed a worker, recorded when it has ended
        self._offsets: dict[str, int] = {}  # read positions in messages.jsonl, ahead of the stored ones
        self._progress: dict[str, dict[str, Any]] = {}
        self._written: dict[str, float] = {}
        self._linger: dict[str, int] = {}  # ended jobs whose worker still runs: signals sent so far
        self._troubles: dict[str, _JobTrouble] = {}
        self._unattached: dict[str, float] = {}  # left running, not re-attached yet: when to try again
        self._swept = -HOST_SWEEP_S  # when hosts of ended jobs were last looked for: at once on leading
        self._unreadable: dict[str, set[str]] = {}  # per job: why messages were skipped (recorded once)
        # Recordings checked (and repaired) off this thread: `rerun rrd verify` takes a fraction of a second.
        self._recording_checks = ThreadPoolExecutor(1, thread_name_prefix="recording-check")
        self._recording_notes: dict[str, Future[str | None]] = {}
        self._store_error: tuple[str, float] | None = None
        self._failed_ticks = 0
        self._rounds = 0  # rounds supervised while leading: what "the supervisor has looked again" waits on
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    # -- life ---------------------------------------------------------------------------------
    def start(self) -> None:
        self._try_to_lead()
        if not self._active:
            logger.warning(
                "%s supervises this store: this service serves the API and stands by, and takes over "
                "when that one stops",
                self._holder(),
            )
        self._thread = threading.Thread(target=self._loop, name="supervisor", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop supervising. Workers keep running; the next service start re-attaches to them."""
        self._stopping.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self._recording_checks.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            self._active = False
            if self.store_lock is not None:
                self.store_lock.release()

    def wake(self) -> None:
        self._wake.set()

    @property
    def active(self) -> bool:
        return self._active

    @property
    def running_jobs(self) -> int:
        return len(self._handles)

    @property
    def rounds(self) -> int:
        """How many rounds over the jobs this supervisor has made while leading."""
        return self._rounds

    def health(self) -> SupervisorHealth:
        if self._stopping.is_set():
            return SupervisorHealth("stopped", None, ["the service is stopping"])
        problems = []
        if self._store_error is not None:
            error, since = self._store_error
            problems.append(
                f"the job store refuses writes ({error}) for {time.time() - since:.0f} s: job records are "
                "behind their workers and catch up when it accepts them again"
            )
        for job_id, trouble in list(self._troubles.items())[:5]:
            problems.append(f"job {job_id} cannot be supervised: {trouble.message}")
        if self._active:
            return SupervisorHealth("active", None, problems)
        return SupervisorHealth("standby", self._holder(), problems)

    def _holder(self) -> str:
        return self.store_lock.holder() if self.store_lock is not None else "another service"

    def _try_to_lead(self) -> None:
        with self._lock:
            if self._active or self._stopping.is_set():
                return
            try:
                got = self.store_lock is None or self.store_lock.try_acquire()
            except (SQLAlchemyError, OSError) as err:
                self._note_store_error(err)
                return
            if got:
                self._active = True
                logger.info("%s supervises the job store", self.me)
                self.recover()

    def _step_down(self) -> None:
        """The lock is gone (its connection dropped): stop at once, forget every worker, stand by."""
        with self._lock:
            logger.error("lost the supervisor lock: standing by; workers keep running for whoever takes over")
            self._active = False
            for table in self._per_job():
                table.clear()
            self._unattached.clear()

    def _loop(self) -> None:
        while not self._stopping.is_set():
            if not self._active:
                self._try_to_lead()
                delay = self.settings.poll_interval_s if self._active else STANDBY_POLL_S
            elif self.store_lock is not None and not self._lock_held():
                self._step_down()
                delay = STANDBY_POLL_S
            else:
                self._keep_up()
                ok = self.tick()
                self._rounds += 1
                delay = self.settings.poll_interval_s
                if not ok:  # the store refused a write: try again, less often while it goes on
                    delay = min(MAX_BACKOFF_S, delay * 2 ** min(self._failed_ticks, 8))
            self._wake.wait(delay)
            self._wake.clear()

    def _keep_up(self) -> None:
        """Every ``UPKEEP_PERIOD_S`` while leading, from the first round on (a standby that takes over too)."""
        if self.upkeep is None or time.monotonic() - self._upkept < UPKEEP_PERIOD_S:
            return
        self._upkept = time.monotonic()
        try:
            self.upkeep()
        except Exception:
            logger.exception("upkeep failed")

    def _lock_held(self) -> bool:
        """Asked of the lock at most every ``LOCK_CHECK_S`` (for PostgreSQL it is a query); a lost
        lock stops supervising within that time, and claims stay compare-and-set meanwhile."""
        assert self.store_lock is not None
        if time.monotonic() - self._lock_checked < LOCK_CHECK_S:
            return True
        self._lock_checked = time.monotonic()
        try:
            return self.store_lock.still_held()
        except Exception:
            logger.exception("could not check the supervisor lock")
            return False

    # -- the work -----------------------------------------------------------------------------
    def recover(self) -> None:
        """Jobs left running by an earlier life of the service: re-attach, or record how they ended."""
        with self._lock:
            with self.sessions() as session:
                active = session.scalars(select(Job.id).where(Job.state.in_([s.value for s in ACTIVE]))).all()
            for job_id in active:
                self._reattach_guarded(job_id)
            self._check_leases()

    def tick(self) -> bool:
        """One round over every job; False when the store refused a write (the next round retries)."""
        with self._lock:
            if not self._active:
                return True
            ok = True
            now = time.monotonic()
            for job_id, due in list(self._unattached.items()):  # their executor did not answer on re-attaching
                if now >= due:
                    ok = self._reattach_guarded(job_id) and ok
            for job_id in list(self._handles):
                ok = self._guarded(job_id, self._follow) and ok
            self._sweep_hosts()  # before launching: a host left behind may hold a queued job's robot
            ok = self._launch_queued() and ok
            ok = self._record_recording_notes() and ok
            if ok:
                self._failed_ticks = 0
                self._store_error = None
            else:
                self._failed_ticks += 1
            return ok

    def _sweep_hosts(self) -> None:
        """Hosts of jobs whose end is recorded and that nobody follows (a Ray actor outlives a
        service that stopped between its job's end and its worker's exit): each holds a process on
        its node, and the robot it ran, so that no later job on that robot could be placed. Each is
        followed until its worker exits (stopped if it lingers), which removes it; one with no
        worker (never placed, or its node gone) is released at once."""
        if not isinstance(self.executor, KeepsHosts) or time.monotonic() - self._swept < HOST_SWEEP_S:
            return
        self._swept = time.monotonic()
        try:
            hosted = [job_id for job_id in self.executor.leftover_hosts() if job_id not in self._handles]
            if not hosted:
                return
            with self.sessions() as session:
                ended = session.scalars(
                    select(Job).where(Job.id.in_(hosted), Job.state.in_([s.value for s in TERMINAL]))
                ).all()
        except (ExecutorUnavailable, SQLAlchemyError) as err:
            logger.warning("could not look for hosts left behind by ended jobs: %s", _short(err))
            return
        for job in ended:
            run_dir = Path(job.run_dir)
            worker_id = job.worker_id or self._link(job).read_worker_id()
            try:
                handle = self.executor.attach(worker_id, run_dir) if worker_id else None
                if handle is not None:
                    self._handles[job.id] = handle  # _follow stops it if it lingers; its exit removes the host
                    logger.info("job %s has ended and its host is still on the cluster: following it", job.id)
                    continue
                self.executor.release(job.id, run_dir)
                logger.info("job %s: released its host, left on the cluster after the job's end", job.id)
            except ExecutorUnavailable as err:
                logger.warning("job %s: its host, left after its end, could not be released: %s", job.id, err)

    def _reattach_guarded(self, job_id: str) -> bool:
        """Re-attach to a job left running; one that could not be (its executor did not answer, its
        store refused) is tried again every ``REATTACH_RETRY_S`` until it is followed or its end recorded."""
        self._unattached[job_id] = time.monotonic() + REATTACH_RETRY_S
        ok = self._guarded(job_id, self._reattach)
        if ok and job_id not in self._troubles:
            self._unattached.pop(job_id, None)
        return ok

    def _guarded(self, job_id: str, step: Callable[[str], None]) -> bool:
        """Run one job's step in isolation; False only when the store refused its write."""
        try:
            step(job_id)
        except StaleDataError:  # another writer changed the job first: read it again next tick
            logger.debug("job %s changed under the supervisor; it is read again", job_id)
        except (SQLAlchemyError, OSError) as err:
            if isinstance(err, OSError) and not _is_store_error(err):
                self._note_trouble(job_id, err)
                return True
            self._note_store_error(err)
            return False
        except Exception as err:  # a bad record: this job's problem, not the others'
            self._note_trouble(job_id, err)
        else:
            self._troubles.pop(job_id, None)
        return True

    def _note_store_error(self, err: BaseException) -> None:
        text = _short(err)
        if self._store_error is None or self._store_error[0] != text:
            logger.error("the job store refused a write (%s): retrying with backoff", text)
            self._store_error = (text, time.time() if self._store_error is None else self._store_error[1])

    def _note_trouble(self, job_id: str, err: BaseException) -> None:
        now, text = time.time(), _short(err)
        trouble = self._troubles.get(job_id)
        if trouble is None or trouble.message != text or now - trouble.logged > ERROR_LOG_PERIOD_S:
            if isinstance(err, ExecutorUnavailable):  # a slow or cut-off cluster, asked again: not a bug
                logger.warning("job %s: %s (asked again)", job_id, text)
            else:
                logger.error("job %s: %s", job_id, text, exc_info=err)
            self._troubles[job_id] = _JobTrouble(text, trouble.since if trouble else now, now)

    @contextmanager
    def _session(self) -> Iterator[Session]:
        with self.sessions() as session:
            try:
                yield session
            except BaseException:
                session.rollback()
                raise

    def _reattach(self, job_id: str) -> None:
        with self._session() as session:
            job = session.get(Job, job_id)
            if job is None or JobState(job.state) not in ACTIVE:
                return
            run_dir = Path(job.run_dir)
            link = self.executor.transport(run_dir)
            worker_id = job.worker_id or link.read_worker_id()
            if worker_id is not None and job.worker_id is None:
                # Its launcher stopped after starting the worker and before recording it here.
                job.worker_id, job.executor = worker_id, self.executor.name
                add_event(
                    session,
                    job,
                    "worker_started",
                    f"worker {worker_id} started (recorded by {self.me} on taking over: the supervisor "
                    "that started it stopped before recording it)",
                )
            # Without a recorded id, an executor that finds workers by job (Ray's) may still know one.
            handle = self.executor.attach(worker_id or "", run_dir)
            if handle is not None:
                self._handles[job.id] = handle  # followed from now on, even if this commit fails
                job.worker_id = handle.worker_id
                add_event(session, job, "reattached", f"{self.me} re-attached to worker {handle.worker_id}")
                session.commit()
                logger.info("re-attached job %s (worker %s)", job.id, handle.worker_id)
                return
            if worker_id is None and job.state == JobState.running.value:
                # Claimed, and its launcher stopped before it recorded a worker: no worker ran it (one
                # runs only once its id is recorded, server/worker.py). It goes back to the queue.
                self._requeue(session, job)
                session.commit()
                self._publish(job, [])
                return
            drained = self._drain(session, job, final=True)
            self._finish(session, job, ExitStatus(code=None, known=False), link.read_exit(), restart=True)
            self._release_robot(session, job)
            session.commit()
        self._check_recording(job)
        self._forget(job_id)
        self._publish(job, drained.messages)

    def _requeue(self, session: Session, job: Job) -> None:
        transition(
            session,
            job,
            JobState.queued,
            f"queued again by {self.me}: the supervisor that claimed it stopped before starting its worker",
        )
        job.started_at = job.heartbeat_at = None
        self._release_robot(session, job)
        logger.info("job %s queued again: claimed, never started", job.id)

    def _follow(self, job_id: str) -> None:
        handle = self._handles[job_id]
        with self._session() as session:
            job = session.get(Job, job_id)
            if job is None:
                logger.error("job %s vanished from the store: its worker %s is no longer followed", job_id, handle)
                self._forget(job_id)
                return
            before = job.updated_at
            status = handle.poll()
            ended = JobState(job.state) in TERMINAL
            record = None if ended else self._link(job).read_exit()
            final = status is not None or record is not None
            drained = self._drain(session, job, final=final)
            if handle.worker_id and job.worker_id != handle.worker_id:  # its first record failed to commit
                job.worker_id, job.executor = handle.worker_id, self.executor.name
            if not ended and final:
                self._finish(session, job, status, record)
            elif not ended:
                self._escalate_abort(session, job, handle)
                self._check_heartbeat(session, job, handle)
            if status is not None:
                job.exit_code = status.code
                if handle.worker_id:
                    add_event(session, job, "worker_exited", f"worker {handle.worker_id} exited: {status.describe()}")
                self._release_robot(session, job)
            elif ended or record is not None:
                self._stop_lingering(session, job, handle)
            changed = job.updated_at != before
            session.commit()
        self._remember(job_id, drained)
        if status is not None:
            self._forget(job_id)
            self._check_recording(job)
        self._publish(job if changed else None, drained.messages, job_id)

    def _launch_queued(self) -> bool:
        if self._stopping.is_set():
            return True
        free = self.settings.max_concurrent_jobs - len(self._handles)
        try:
            with self.sessions() as session:
                held = leases.holders(session)
                oldest_first = (Job.created_at, Job.id)
                waiting = session.execute(
                    select(Job.id, Job.robot, Job.queue_reason)
                    .where(Job.state == JobState.queued.value, Job.robot.is_not(None))
                    .order_by(*oldest_first)
                    .limit(MAX_WAITING_REASONS)
                ).all()
                queued: list[str] = []
                if free > 0:  # a job whose robot is busy takes no slot: the next ones start
                    query = select(Job.id).where(Job.state == JobState.queued.value)
                    if held:
                        query = query.where(Job.robot.is_(None) | Job.robot.not_in(list(held)))
                    queued = list(session.scalars(query.order_by(*oldest_first).limit(free)).all())
        except SQLAlchemyError as err:
            self._note_store_error(err)
            return False
        ok = True
        for job_id, robot, reason in waiting:
            if job_id not in queued and reason != leases.waiting_reason(robot or "", held.get(robot or "")):
                ok = self._guarded(job_id, self._note_waiting) and ok
        for job_id in queued:
            ok = self._guarded(job_id, self._launch) and ok
        for job_id in set(held.values()) - set(self._handles):  # held by a job this process does not follow
            ok = self._guarded(job_id, self._check_lease) and ok
        return ok

    def _note_waiting(self, job_id: str) -> None:
        """A queued job's reason, kept current: which robot it waits for and which job holds it."""
        with self._session() as session:
            job = session.get(Job, job_id)
            if job is None or job.state != JobState.queued.value or job.robot is None:
                return
            lease = session.get(RobotLease, job.robot)
            reason = leases.waiting_reason(job.robot, lease.job_id if lease is not None else None)
            if reason == job.queue_reason:
                return
            job.queue_reason = reason
            job.updated_at = time.time()
            if reason is not None:
                add_event(session, job, "waiting", reason)
            session.commit()
        self._publish(job, [])

    def _release_robot(self, session: Session, job: Job) -> None:
        """The job's worker is gone: its robot is free for the next job, in the same commit."""
        if leases.release(session, job):
            add_event(session, job, "robot_released", f"robot {job.robot} is free for the next job")

    def _check_lease(self, job_id: str) -> None:
        """A robot held by a job this process does not follow: an ended job whose worker outlived an
        earlier life of the service is followed until it exits; one whose worker is gone lets go.
        An active job is left to whoever claimed it (another supervisor's claim, a moment ago)."""
        with self._session() as session:
            job = session.get(Job, job_id)
            if job is not None and (JobState(job.state) not in TERMINAL or job.id in self._handles):
                return
            if job is None:  # a lease whose job has vanished from the store holds nothing
                for lease in session.scalars(select(RobotLease).where(RobotLease.job_id == job_id)).all():
                    lease.job_id = lease.since = None
                session.commit()
                return
            worker_id = job.worker_id or self._link(job).read_worker_id()
            handle = self.executor.attach(worker_id, Path(job.run_dir)) if worker_id else None
            if handle is not None:
                self._handles[job.id] = handle  # _follow releases the robot when it exits
                return
            self._release_robot(session, job)
            session.commit()
        self._publish(job, [])

    def _check_leases(self) -> None:
        with self.sessions() as session:
            held = leases.holders(session)
        for job_id in set(held.values()) - set(self._handles):
            self._guarded(job_id, self._check_lease)

    def _robot_changed(self, job: Job) -> str | None:
        """Why a queued job may not start on its robot: the robot is no longer configured, or not as
        it was when the job was submitted (another address, another configuration)."""
        pinned = job.robot_entry or {}
        robot = self.settings.robot_registry.get(job.robot or "")
        if robot is None:
            return (
                f"robot {job.robot} is no longer configured (SCRAPELAB_ROBOTS): submit the job again "
                "for a configured robot (GET /api/robots)"
            )
        if robot.digest() != pinned.get("digest"):
            was, now = f"{pinned.get('address')}:{pinned.get('port')}", f"{robot.address}:{robot.port}"
            change = f"its address is now {now}, not {was}" if was != now else "its configuration changed"
            return f"robot {job.robot} is not as it was when this job was submitted ({change}): submit it again"
        return None

    def _launch(self, job_id: str) -> None:
        threads = max(1, (os.cpu_count() or 1) // self.settings.max_concurrent_jobs)
        env = {
            "SCRAPELAB_TORCH_THREADS": str(threads),
            "OMP_NUM_THREADS": str(threads),
            "SCRAPELAB_WORKER_NICE": str(self.settings.worker_nice),
        }
        with self._session() as session:
            job = session.get(Job, job_id)
            if job is None or job.state != JobState.queued.value:
                return
            if job.robot is not None:
                changed = self._robot_changed(job)
                if changed is not None:
                    transition(session, job, JobState.failed, changed)
                    session.commit()
                    self._publish(job, [])
                    return
                held = self.executor.robot_held(job.robot) if isinstance(self.executor, KeepsHosts) else None
                if held is not None:  # by a host left on the cluster: it waits (_sweep_hosts frees it)
                    if job.queue_reason != held:
                        job.queue_reason, job.updated_at = held, time.time()
                        add_event(session, job, "waiting", held)
                        session.commit()
                        self._publish(job, [])
                    return
                holder = leases.claim(session, job)
                if holder is not None:  # taken since this round looked: it waits, and says so
                    session.rollback()
                    self._note_waiting(job_id)
                    return
            job.queue_reason = None
            env.update(self.worker_env(job) if self.worker_env else {})
            transition(session, job, JobState.running, f"claimed by {self.me}: starting its worker")
            try:
                # The claim: a compare-and-set on the job (and its robot's lease), so no other writer
                # starts this job too, nor another job on the same robot.
                session.commit()
            except IntegrityError:  # two first claims of a robot's lease: the other one won
                session.rollback()
                logger.debug("job %s: its robot %s was claimed by another writer first", job_id, job.robot)
                return
            try:
                handle = self.executor.launch(job.id, Path(job.run_dir), env)
            except Exception as err:  # claimed but not started: it must end, not stay "running"
                reason = f"the worker could not be started: {err}"
                self._handles[job.id] = _NeverStarted(reason=reason)
                self._hung[job.id] = reason
                logger.error("job %s: %s", job.id, reason)
                return
            self._handles[job.id] = handle
            job.worker_id, job.executor, job.heartbeat_at = handle.worker_id, self.executor.name, utcnow()
            add_event(session, job, "worker_started", f"worker {handle.worker_id} started")
            session.commit()
        self._publish(job, [])

    # -- requests from the API ----------------------------------------------------------------
    def abort(self, job_id: str, by: str) -> Job:
        """Record an abort (one winner), ask the run to stop; the active supervisor escalates."""

        def ask(session: Session, job: Job) -> None:
            state = JobState(job.state)
            if state in TERMINAL:
                raise IllegalTransition(f"job {job_id} has already ended ({state.value}): nothing to abort")
            if state is JobState.queued:
                transition(session, job, JobState.aborted, f"aborted by {by} before it started", by=by)
                return
            if job.abort_requested_at is not None:
                raise IllegalTransition(
                    f"job {job_id} is already being aborted (asked by {job.abort_requested_by} "
                    f"{_seconds_since(job.abort_requested_at):.0f} s ago)"
                )
            _refuse_during_reset(job)
            job.abort_requested_at, job.abort_requested_by = utcnow(), by
            # A scraping run and training stop cooperatively; an evaluation's stop is SIGTERM, sent by the tick.
            job.abort_stage = ABORT_ASKED if job.kind in ("scrape", "train") else ABORT_NONE
            add_event(session, job, "abort_requested", f"abort requested by {by}", by=by)

        job = self._operator_action(job_id, ask)
        if job.abort_requested_by == by and JobState(job.state) in ACTIVE:
            try:
                if job.kind in ("scrape", "train"):
                    self._link(job).send_command(Command(cmd=CommandName.abort, by=by))
            except OSError as err:  # the escalation still stops it: SIGTERM after the grace period
                logger.warning("job %s: the abort could not reach the run (%s): it will be signalled", job_id, err)
            job = self._settle_if_gone(job)
        self.wake()
        return job

    def reset(self, job_id: str, by: str) -> Job:
        """Record a reset (one winner) and deliver it to the stuck run."""

        def ask(session: Session, job: Job) -> None:
            if job.state != JobState.needs_attention.value:
                raise IllegalTransition(
                    f"job {job_id} is {job.state}: reset is for a scraping run that needs attention "
                    "(a stuck scraper), after the operator freed it"
                )
            if job.abort_requested_at is not None:
                raise IllegalTransition(
                    f"job {job_id} is being aborted (asked by {job.abort_requested_by}): it cannot be reset"
                )
            _refuse_during_reset(job)
            job.reset_requested_at, job.reset_requested_by = utcnow(), by
            add_event(session, job, "reset_requested", f"{by} freed the scraper and asked to resume", by=by)

        job = self._operator_action(job_id, ask)
        try:
            self._link(job).send_command(Command(cmd=CommandName.reset, by=by))
        except OSError as err:
            why = err.strerror or str(err)

            def withdraw(session: Session, job: Job) -> None:
                job.reset_requested_at = job.reset_requested_by = None
                add_event(session, job, "reset_failed", f"the reset could not be delivered to the run: {why}", by=by)

            self._operator_action(job_id, withdraw)
            raise StoreUnavailable(
                f"the reset could not be delivered to the run ({why}): the job still needs "
                "attention; free disk space in the data directory, then reset again"
            ) from err
        self.wake()
        return job

    def change_details(self, job_id: str, changes: dict[str, str | None], by: str) -> Job:
        """Set a job's name, sample or notes (store.change_details: one event says who changed what),
        a compare-and-set as every other write of the row: the supervisor may write it meanwhile."""
        return self._operator_action(job_id, lambda session, job: change_details(session, job, changes, by))

    def _operator_action(self, job_id: str, change: Callable[[Session, Job], object]) -> Job:
        """Apply ``change`` as a compare-and-set: re-read and re-check while another writer wins."""
        for _ in range(OPERATOR_TRIES):
            with self._session() as session:
                job = self._get(session, job_id)
                change(session, job)  # raises IllegalTransition when the job's state forbids it
                try:
                    session.commit()
                except StaleDataError:
                    session.rollback()
                    continue
                except SQLAlchemyError as err:
                    raise StoreUnavailable(
                        f"the job store refused the change ({_short(err)}): nothing was changed; try again"
                    ) from err
            self._publish(job, [])
            return job
        raise StoreUnavailable(f"job {job_id} kept changing while this request tried to change it: try again")

    def _settle_if_gone(self, job: Job) -> Job:
        """An abort of a job whose worker has already ended ends the job now, not at the next tick."""
        if not self._active:
            return job
        with self._lock:
            handle = self._handles.get(job.id)
            if handle is not None and handle.poll() is not None:
                self._guarded(job.id, self._follow)
            with self.sessions() as session:  # as it is now, whichever round ended it
                return self._get(session, job.id)

    # -- internals ----------------------------------------------------------------------------
    def _get(self, session: Session, job_id: str) -> Job:
        job = session.get(Job, job_id)
        if job is None:
            raise JobNotFound(job_id)
        return job

    def _publish(self, job: Job | None, messages: list[dict[str, Any]], job_id: str = "") -> None:
        """To stream subscribers, after the commit: the worker's messages, then the changed record."""
        for msg in messages:
            self.broadcaster.publish(job.id if job is not None else job_id, msg)
        if job is not None:
            item = {"type": "job", "job": self.snapshot(job)}
            self.broadcaster.publish(job.id, item)
            self.broadcaster.publish(ALL_JOBS, item)

    def _remember(self, job_id: str, drained: _Drained) -> None:
        self._offsets[job_id] = drained.offset
        self._progress[job_id] = drained.progress
        if drained.written is not None:
            self._written[job_id] = drained.written

    def _per_job(self) -> tuple[dict[str, Any], ...]:
        """What this process keeps in memory about the jobs it follows."""
        return (self._handles, self._hung, self._offsets, self._progress, self._written, self._linger, self._unreadable)

    def _forget(self, job_id: str) -> None:
        for table in self._per_job():
            table.pop(job_id, None)
        self._troubles.pop(job_id, None)
        self._unattached.pop(job_id, None)

    def _drain(self, session: Session, job: Job, final: bool = False) -> _Drained:
        """Apply the worker's new messages to the job's record (not to memory: see ``_remember``).

        Events and state changes are written at once (with the read position, so that a restarted
        service applies none twice). Progress and the read position alone are written at most every
        ``PROGRESS_WRITE_PERIOD_S``: subscribers see every message live anyway, and a re-read of
        progress or telemetry after a restart changes nothing.
        """
        offset = self._offsets.get(job.id, job.messages_offset)
        lines, offset = self._link(job).read_messages(offset)
        messages = self._parse(session, job, lines)
        progress = dict(self._progress.get(job.id, job.progress or {}))
        important = final
        for msg in messages:
            if isinstance(msg, ProgressMessage):
                progress.update({k: v for k, v in to_wire(msg).items() if k not in ("v", "type")})
            elif isinstance(msg, StateMessage):
                progress.update(run_state=msg.state, run_reason=msg.reason)
                self._apply(session, job, msg)
                important = True
            elif isinstance(msg, EventMessage | ResultMessage):
                self._apply(session, job, msg)
                important = True
        now = time.monotonic()
        written = None
        if important or now - self._written.get(job.id, float("-inf")) >= PROGRESS_WRITE_PERIOD_S:
            written = now
            if progress != job.progress:
                job.progress = dict(progress)
                job.updated_at = time.time()
            if offset != job.messages_offset:
                job.messages_offset = offset
        if important:
            job.updated_at = time.time()
        return _Drained([to_wire(msg) for msg in messages], offset, progress, written)

    def _link(self, job: Job) -> Transport:
        return self.executor.transport(Path(job.run_dir))

    def _parse(self, session: Session, job: Job, lines: list[dict[str, Any]]) -> list[Message]:
        """The worker's messages in the vocabulary; one it cannot read (a newer worker, a damaged
        line) is recorded as an event of the job, once per reason, and skipped."""
        messages = []
        for line in lines:
            try:
                messages.append(parse_message(line))
            except ValueError as err:
                seen = self._unreadable.setdefault(job.id, set())
                if str(err) not in seen and len(seen) < 20:
                    seen.add(str(err))
                    add_event(session, job, "unreadable_message", f"a message from the worker was skipped: {err}")
        return messages

    def _apply(self, session: Session, job: Job, msg: Message) -> None:
        if isinstance(msg, StateMessage):
            try:
                if msg.state == JobState.needs_attention.value and job.state == JobState.running.value:
                    transition(session, job, JobState.needs_attention, msg.reason)
                elif msg.state == JobState.needs_attention.value and job.state == JobState.needs_attention.value:
                    # The run answered a reset by asking again (the arm still unreachable, the fault
                    # still there): the job still needs a person, and may be reset again.
                    job.reset_requested_at = job.reset_requested_by = None
                    add_event(session, job, "state", f"still needs attention: {msg.reason}")
                elif msg.state not in {s.value for s in TERMINAL} and job.state == JobState.needs_attention.value:
                    transition(session, job, JobState.running, f"resumed: {msg.state}")
                    job.reset_requested_at = job.reset_requested_by = None
            except IllegalTransition:
                pass  # a late message after the job's end changes nothing
        elif isinstance(msg, EventMessage):
            where = {"region": msg.region, "pass": msg.pass_index, "sim_time": msg.sim_time, "wall_time": msg.wall_time}
            data = {**{k: v for k, v in where.items() if v is not None}, **msg.data}
            add_event(session, job, msg.kind.value, msg.message, msg.by, data)
        elif isinstance(msg, ResultMessage):
            job.result = msg.summary

    def _finish(
        self,
        session: Session,
        job: Job,
        status: ExitStatus | None,
        record: dict[str, Any] | None,
        restart: bool = False,
    ) -> None:
        """End the job: by the worker's own exit record when it left one, else by how it died."""
        if status is not None:
            job.exit_code = status.code
        died = status.describe() if status is not None else "exit status unknown"
        if record is not None:
            state, reason = JobState(record["state"]), str(record["reason"])
            if state is JobState.aborted and job.abort_requested_by is not None:
                reason = operators_abort(reason, job.abort_requested_by)
            if record.get("result") is not None:
                job.result = record["result"]
        elif job.id in self._hung:
            state, reason = JobState.failed, self._hung[job.id]
        elif job.abort_requested_at is not None:
            state, reason = JobState.aborted, f"aborted by {job.abort_requested_by} ({died})"
        elif restart:
            state = JobState.failed
            reason = "the worker ended while the service was down and left no exit record (killed?)"
        else:
            state, reason = JobState.failed, died_reason(died, self._link(job).log_tail(5), Path(job.run_dir))
        job.reset_requested_at = job.reset_requested_by = None
        transition(session, job, state, reason)
        session.info.setdefault(_ENDS, []).append((job.id, state.value, reason))  # logged once committed
        if record is not None and record.get("robot_released"):
            # The run let go of the arm before it reported its end: the robot is free in the same
            # transaction as the job's end, while the worker still closes its viewers. Otherwise it
            # is freed with the record of the worker's exit (it may still hold the connection).
            self._release_robot(session, job)

    def _check_recording(self, job: Job) -> None:
        """The worker is gone: a recording it could not close is repaired, or said to be partial."""
        if self.check_recording is not None:
            self._recording_notes[job.id] = self._recording_checks.submit(self.check_recording, Path(job.run_dir))

    def _record_recording_notes(self) -> bool:
        ok = True
        for job_id, future in list(self._recording_notes.items()):
            if future.done():
                ok = self._guarded(job_id, self._add_recording_note) and ok
        return ok

    def _add_recording_note(self, job_id: str) -> None:
        note = self._recording_notes[job_id].result()
        if note:
            with self._session() as session:
                job = session.get(Job, job_id)
                if job is not None:
                    add_event(session, job, "recording", note)
                    session.commit()
            if job is not None:
                self._publish(job, [])
        del self._recording_notes[job_id]

    def _signal(self, session: Session, job: Job, handle: WorkerHandle, sig: signal.Signals, why: str = "") -> None:
        handle.send_signal(sig)
        add_event(session, job, "signal", f"{sig.name} sent to the worker's process group{why}")

    def _escalate_abort(self, session: Session, job: Job, handle: WorkerHandle) -> None:
        if job.abort_requested_at is None or job.abort_stage >= ABORT_KILL:
            return
        waited = _seconds_since(job.abort_requested_at)
        grace, kill = self.settings.abort_grace_s, self.settings.kill_grace_s
        if job.abort_stage == ABORT_NONE or (job.abort_stage == ABORT_ASKED and waited > grace):
            self._signal(session, job, handle, signal.SIGTERM)
            job.abort_stage = ABORT_TERM
        elif job.abort_stage == ABORT_TERM and waited > grace + kill:
            self._signal(session, job, handle, signal.SIGKILL)
            job.abort_stage = ABORT_KILL

    def _stop_lingering(self, session: Session, job: Job, handle: WorkerHandle) -> None:
        """A worker that reported its end but does not exit (its viewers hang) is stopped after a while."""
        waited = _seconds_since(job.finished_at) if job.finished_at else 0.0
        sent = self._linger.get(job.id, 0)
        if sent == 0 and waited > LINGER_S:
            self._signal(session, job, handle, signal.SIGTERM, f": it had not exited {LINGER_S:.0f} s after its end")
            self._linger[job.id] = 1
        elif sent == 1 and waited > LINGER_S + self.settings.kill_grace_s:
            self._signal(session, job, handle, signal.SIGKILL, ": it ignored SIGTERM")
            self._linger[job.id] = 2

    def _check_heartbeat(self, session: Session, job: Job, handle: WorkerHandle) -> None:
        age = self._link(job).heartbeat_age()
        if age is None:  # not yet written: count from the launch
            age = _seconds_since(job.started_at) if job.started_at else 0.0
        else:
            beat = time.time() - age
            if job.heartbeat_at is None or beat - job.heartbeat_at.timestamp() > 5.0:
                job.heartbeat_at = datetime.fromtimestamp(beat, tz=utcnow().tzinfo)
        if age > self.settings.heartbeat_timeout_s and job.id not in self._hung:
            self._hung[job.id] = f"the worker stopped responding (no heartbeat for {age:.0f} s): killed"
            self._signal(session, job, handle, signal.SIGKILL)


def _refuse_during_reset(job: Job) -> None:
    if job.reset_requested_at is not None and _seconds_since(job.reset_requested_at) < RESET_PENDING_S:
        raise IllegalTransition(
            f"job {job.id} is being reset (asked by {job.reset_requested_by} "
            f"{_seconds_since(job.reset_requested_at):.0f} s ago): wait until the run has resumed"
        )


def _is_store_error(err: OSError) -> bool:
    import errno

    return err.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO)


def _short(err: BaseException, limit: int = 200) -> str:
    text = str(getattr(err, "orig", None) or err).strip().splitlines()
    return f"{type(err).__name__}: {text[0][:limit] if text else ''}"


def _seconds_since(moment: datetime) -> float:
    return (utcnow() - moment).total_seconds()


def died_reason(died: str, tail: str, run_dir: Path) -> str:
    """Why a worker that left no end of its own failed, in words: its exit status, the cause where
    it is known (a full disk), and its last lines of output."""
    reason = f"the worker died ({died}) without finishing"
    if channel.disk_full(run_dir, tail):
        reason += ": the disk of its job directory is full (free some space, then run the job again)"
    lines = [line.strip() for line in tail.split(" | ") if line.strip()]
    # The exception it died of, where one of its last lines is one (a line cut off after it by a
    # full disk says nothing), else its last line.
    raised = [line for line in lines if _EXCEPTION_LINE.match(line)]
    last = (raised or lines or [""])[-1]
    return f"{reason}; last output: {last}" if last else reason


_EXCEPTION_LINE = re.compile(r"^[A-Za-z_][\w.]*(Error|Exception|Exit|Interrupt|Unreachable)\b.*")


_BY_SIGNAL = re.compile(r"\b(?:(?:aborted|stopped) by signal|stopped: signal) (SIG[A-Z]+)")


def operators_abort(reason: str, by: str) -> str:
    """The reason of a job its operator ``by`` aborted, naming them, whatever the run said of its end.

    A run's own "aborted by signal SIGTERM" (a scraping run's), "stopped by signal SIGTERM" (an
    evaluation's, which stops on the signal alone) or "stopped: signal SIGTERM" (a training's), where
    that signal was this supervisor's escalation of the abort, becomes "aborted by <by> (its worker
    was sent SIGTERM)"; any other ("stopped: stop requested", a training that saved and stopped on
    its STOP file) is kept after the operator's name."""
    named = _BY_SIGNAL.sub(lambda found: f"aborted by {by} (its worker was sent {found.group(1)})", reason, count=1)
    return named if f"aborted by {by}" in named else f"aborted by {by} ({reason})"
