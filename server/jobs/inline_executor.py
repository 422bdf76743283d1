"""Workers as threads of the service's own process: the same job runners, the same job-directory
files, no process of their own.

``InlineExecutor`` implements ``Executor``: each job runs ``server.jobs.worker_run.run_job``
(what ``python -m server.worker`` runs once its launcher has recorded it) in a thread, against the job's
directory, and the supervisor hears it through the same :class:`~server.jobs.transport.JobDirectory`
as a local worker's. So the supervisor's drain, apply, leases, operator actions, store and REST
paths run unchanged, without starting a Python interpreter per job: the service's logic can be
tested in seconds (``tests/support``), and ``SCRAPELAB_EXECUTOR=inline scrapelab serve`` runs a laptop demo.

What a thread cannot do, and it does not pretend to:

- **No SIGKILL.** A signal reaches a job as its handler (``workflows/stop_signals.py``): SIGTERM and
  SIGINT as the job's own stop. A kill (SIGKILL, or a stop signal the job installed no handler for)
  raises :class:`Killed` in the job's thread: its ``finally`` blocks still run, and a job stuck in
  native code ends only when that code returns. The handle reports the kill once the thread ended.
- **No isolation.** A job that crashes the interpreter, or exhausts its memory, takes the service
  with it; its threads share the service's cores and its environment (what the service tells a
  job, the live viewers' addresses, reaches its thread through ``workflows/job_environ.py``).
- **No life beyond the service.** Its workers end with the process: a restarted service finds none
  to re-attach to (a service restarted in the same process, as tests do, does).

Use the local executor (processes) or Ray for real work on a robot.
"""

from __future__ import annotations

import atexit
import importlib
import itertools
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path

from server.jobs import channel
from server.jobs.executor import ExitStatus, WorkerHandle
from server.jobs.transport import JobDirectory, Transport
from workflows import job_environ, stop_signals

logger = logging.getLogger("scrapelab.inline")

_ids = itertools.count(1)
_lock = threading.Lock()
_live: dict[str, InlineWorker] = {}  # worker id -> its handle, while its thread runs

# The runners' modules, imported once, by the first job, while the others wait: threads share one
# import system, and two jobs importing torch at once can meet a partially initialised module.
RUNNER_MODULES = (
    "workflows.scraping.runner",
    "workflows.telemetry.job",
    "workflows.telemetry.rerun_recording",
    "workflows.telemetry.evaluation_feed",
    "workflows.training.trainer",
    "workflows.training.experiment",
    "workflows.training.evaluation",
)
_imports = threading.Lock()
_imported = False
# How long the process's exit waits for the threads of killed jobs to end (a job in native code
# ends only when that returns): threads still in pybullet or torch when the interpreter goes away
# crash it.
EXIT_JOIN_S = 30.0


def _import_runners() -> None:
    global _imported
    with _imports:
        if not _imported:
            for name in RUNNER_MODULES:
                importlib.import_module(name)
            _imported = True


@atexit.register
def _end_workers_at_exit() -> None:
    """At the process's exit, the jobs still running in threads are killed and waited for: a thread
    cannot outlive its process, and one left in native code while the interpreter finalises crashes
    it (a segfault, or ``terminate called``) after a clean run."""
    with _lock:
        workers = list(_live.values())
    deadline = time.monotonic() + EXIT_JOIN_S
    for worker in workers:  # killed from this thread: no new thread is started at exit
        ident = worker.thread.ident
        if ident is not None:
            worker.killed_by = worker.killed_by or "SIGKILL"
            worker._kill(ident, deadline)
    for worker in workers:
        worker.thread.join(timeout=max(0.0, deadline - time.monotonic()))


class Killed(BaseException):
    """Raised in an inline worker's thread by a kill: the job ends at once, reporting nothing, as a
    killed process would (its ``finally`` blocks run; a process's would not).

    Made in the thread it is raised in, it notes that thread: a kill is raised again until the
    job's own thread has taken it, never while that thread imports a module or starts a thread
    (``_unsafe_to_kill``)."""

    def __init__(self, *args: object) -> None:
        super().__init__(*args)
        # No lock here: it is made at any instruction of its thread, perhaps one holding a lock.
        _took_a_kill.add(threading.get_ident())  # one call, atomic under the GIL


def _unsafe_to_kill(ident: int) -> bool:
    """Whether the thread ``ident`` is where an exception raised in it would do harm a process's
    SIGKILL does not: in an import, or starting a thread. The kill waits until it is out.

    .. warning:: A kill raised in an import aborts it half-way: what the module had imported stays in
       ``sys.modules`` and the next job to import it (torch, say) meets "partially initialized
       module". A thread being started has its parent's ident until it runs: a kill raised then can
       land in it before it has told its parent it started, and the parent waits for that forever,
       in native code no later kill reaches. (Once the new thread runs, the kill may land in the
       parent while it waits: it takes it as it returns from ``start``.)
    """
    frame = sys._current_frames().get(ident)
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        if frame.f_code is _THREAD_START and getattr(frame.f_locals.get("self"), "_ident", 0) is None:
            return True  # the new thread has not run yet: it may still have this thread's ident
        frame = frame.f_back
    return False


_THREAD_START = threading.Thread.start.__code__
_took_a_kill: set[int] = set()  # idents of threads a Killed was raised in, until their worker ends
KILL_RETRY_S = 0.2
UNSAFE_RETRY_S = 0.001


class _JobLog(logging.Handler):
    """The thread's log records into the job's log file, where a worker process's output goes: the
    supervisor quotes its last line as a failure's reason."""

    def __init__(self, path: Path, thread_ident: int) -> None:
        super().__init__(level=logging.INFO)
        self.path = path
        self.thread_ident = thread_ident
        self.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))

    def filter(self, record: logging.LogRecord) -> bool:
        return record.thread == self.thread_ident

    def emit(self, record: logging.LogRecord) -> None:
        try:
            with self.path.open("a", encoding="utf-8") as log:
                log.write(self.format(record) + "\n")
        except OSError:
            self.handleError(record)


class InlineWorker:
    """A job's thread: ``poll`` says how it ended, ``send_signal`` delivers what a thread can take."""

    def __init__(self, run_dir: Path, worker_id: str, env: dict[str, str] | None = None) -> None:
        self.run_dir = run_dir
        self.worker_id = worker_id
        self.env = dict(env or {})
        self.code: int | None = None
        self.killed_by: str | None = None
        # Held to send the thread a signal, and by the thread to mark its end: a signal never reaches
        # a thread that has ended, nor a later thread given the same ident.
        self._signalling = threading.Lock()
        self._ended = False
        self._killer: threading.Thread | None = None
        self.thread = threading.Thread(target=self._run, name=f"inline-worker {run_dir.name}", daemon=True)

    def _run(self) -> None:
        _took_a_kill.discard(threading.get_ident())  # an earlier thread's, of the same ident
        try:
            self._run_job()
        except Killed:  # a kill that arrived while the job was already closing up: it has ended
            pass
        finally:
            with self._signalling:
                self._ended = True
            _took_a_kill.discard(threading.get_ident())

    def _run_job(self) -> None:
        from server.jobs.worker_run import run_job  # the job runners, imported with the first job

        ident = threading.get_ident()
        handler = _JobLog(self.run_dir / channel.LOG, ident)
        (self.run_dir / channel.LOG).touch()  # there from the start, as a worker process's output is
        logging.getLogger().addHandler(handler)
        try:
            job = channel.read_job_file(self.run_dir)
            _import_runners()
            with job_environ.given(self.env):  # a thread's environment is the service's
                self.code = run_job(self.run_dir, job)
        except Killed:
            logger.info("job %s: inline worker killed (%s)", self.run_dir.name, self.killed_by)
        except Exception:  # what a worker process would die of: its log says why
            logger.exception("job %s: inline worker died", self.run_dir.name)
            self.code = 1
        finally:
            logging.getLogger().removeHandler(handler)
            stop_signals.forget(ident)
            with _lock:
                _live.pop(self.worker_id, None)

    def _kill(self, ident: int, deadline: float = float("inf")) -> None:
        """Raise :class:`Killed` in the job's thread, again until that thread has taken it."""
        while time.monotonic() < deadline:
            with self._signalling:
                if self._ended or ident in _took_a_kill:
                    return
                held_back = _unsafe_to_kill(ident)
                if not held_back:
                    stop_signals.raise_in_thread(ident, Killed)
            # Held back, it looks again at once: a job that starts thread after thread is out of
            # Thread.start only for moments (on a loaded machine, hardly ever at a 0.2 s look).
            time.sleep(UNSAFE_RETRY_S if held_back else KILL_RETRY_S)

    def poll(self) -> ExitStatus | None:
        if self.thread.is_alive():
            return None
        if self.killed_by is not None and self.code is None:
            return ExitStatus(code=None, signal=self.killed_by)
        return ExitStatus(code=self.code if self.code is not None else 1)

    def send_signal(self, sig: signal.Signals) -> None:
        with self._signalling:
            ident = self.thread.ident
            if ident is None or self._ended:
                return
            if sig in stop_signals.STOP_SIGNALS and stop_signals.deliver(ident, sig):
                return
            if sig in (signal.SIGKILL, *stop_signals.STOP_SIGNALS):  # a process would die of these
                self.killed_by = sig.name
                if self._killer is None:
                    self._killer = threading.Thread(
                        target=self._kill, args=(ident,), name=f"inline-kill {self.run_dir.name}", daemon=True
                    )
                    self._killer.start()
        # Other signals (SIGSTOP, SIGCONT, ...) have no meaning for a thread: a test that needs
        # them needs a worker process.


class InlineExecutor:
    """Jobs in threads of this process: see the module's docstring for what that cannot do."""

    name = "inline"

    def transport(self, run_dir: Path) -> Transport:
        return JobDirectory(run_dir)

    def launch(self, job_id: str, run_dir: Path, env: dict[str, str]) -> WorkerHandle:
        # ``env``'s thread counts and niceness are for a process of its own (a thread shares the
        # service's); what it tells the job (the live viewers' addresses) reaches it by job_environ.
        worker_id = f"inline:{os.getpid()}:{next(_ids)}"
        channel.write_worker_id(run_dir, worker_id)  # recorded before it runs, as a process's is
        handle = InlineWorker(run_dir, worker_id, env)
        with _lock:
            _live[worker_id] = handle
        handle.thread.start()
        return handle

    def attach(self, worker_id: str, run_dir: Path) -> WorkerHandle | None:
        with _lock:
            return _live.get(worker_id)
