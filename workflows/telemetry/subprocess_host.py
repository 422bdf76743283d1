"""Any consumer of a run's messages, hosted in a child process.

The run's interpreter then only appends messages to a list and, every ``batch_interval_s`` (and at
once for any message that is not a telemetry frame: a state change, an event), pickles the batch
into a non-blocking pipe. There is no thread in the run's process: a second thread there would
take the interpreter lock from the control loop at every wake-up, which cost the run 5-8 % of its
control-step rate on this 2-core machine (benchmarks/telemetry_overhead.py). Encoding the
recording or drawing the scene takes none of the run's time::

    recorder = SubprocessConsumer(RECORDER, run_dir / "recording.rrd", scene=scene, grpc_url=url)
    view = SubprocessConsumer(VIEW, scene, port=8081)
    view.ready().info["url"]  # where browsers connect

The child is a fresh interpreter (``python -c``, not ``multiprocessing``: its ``spawn`` re-imports
the parent's main module, and a worker's imports torch) that builds the consumer itself from a
factory and its arguments, sent as the first message of the pipe. The factory may be named
(``"package.module:name"``, as :data:`RECORDER` and :data:`VIEW`): the run's process then never
imports rerun or viser at all.

**Starting never holds up the run**: the constructor returns once the child is spawned (a few
milliseconds); what the run sends while the child imports and sets up waits in the pipe and a
bounded backlog, and the child reads it all, from the first message, once it is ready. Only
:meth:`ready` waits for the child, and :meth:`finish` (the end of the run).

Messages cross as pickled message models (the same classes on both sides: the child runs this
tree). Measured against sending ``to_wire`` dicts and ``parse_message``-ing them in the child, per
telemetry frame on a 2-core machine (batches of 1000): 2.2 us of the run's interpreter against 2.8,
2.8 us of the child's against 5.0, for 313 bytes against 260.

When the child falls behind (or stops: a hung viewer), the pipe fills, what does not fit waits in
a bounded buffer, and beyond that telemetry frames are dropped and counted, never waited for;
state changes, events and results are kept. If the parent dies (even by SIGKILL) the child reads
the end of the pipe and closes its consumer: the recording then even gets its footer.
"""

from __future__ import annotations

import contextlib
import fcntl
import importlib
import io
import logging
import os
import pickle
import select
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

from workflows.messages import Message, TelemetryMessage
from workflows.telemetry.consumer import BackgroundConsumer

logger = logging.getLogger(__name__)

_START_TIMEOUT_S = 60.0
TELEMETRY_NICENESS = 5
_HEADER = 8  # bytes of a frame's length (little-endian); a frame is one pickled object
_END = (0).to_bytes(_HEADER, "little")  # a zero-length frame: the run is over
_F_SETPIPE_SZ = getattr(fcntl, "F_SETPIPE_SZ", 1031)
PIPE_BYTES = 1 << 20  # Linux's default upper bound (/proc/sys/fs/pipe-max-size)
_CHILD = "import sys; from workflows.telemetry.subprocess_host import host; host(int(sys.argv[1]), int(sys.argv[2]))"
_PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])  # where ``workflows`` can be imported from

RECORDER = "workflows.telemetry.rerun_recording:RerunRecorder"
LIVE_DRAIN_S = 5.0  # at most this long, after its close, for a recorder's live stream to send the rest
VIEW = "workflows.telemetry.viser_view:ViserView"

Factory = Callable[..., BackgroundConsumer] | str
"""What builds the hosted consumer: a picklable callable, or its name, ``"package.module:name"``."""


def _resolve(factory: Factory) -> Callable[..., BackgroundConsumer]:
    if not isinstance(factory, str):
        return factory
    module, _, name = factory.partition(":")
    built: Callable[..., BackgroundConsumer] = getattr(importlib.import_module(module), name)
    return built


def _frame(obj: Any) -> bytes:
    payload = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return len(payload).to_bytes(_HEADER, "little") + payload


def _read(stream: BinaryIO | io.RawIOBase, size: int) -> bytes:
    """``size`` bytes, or fewer if the pipe ends first."""
    data = b""
    while len(data) < size:
        chunk = stream.read(size - len(data))
        if not chunk:
            break
        data += chunk
    return data


def _frames(stream: BinaryIO | io.RawIOBase) -> Iterator[Any]:
    """The objects written to ``stream``, until an end frame; EOFError if the pipe ends first."""
    while True:
        header = _read(stream, _HEADER)
        if len(header) < _HEADER:  # the writer is gone (killed, or crashed)
            raise EOFError("the pipe ended")
        size = int.from_bytes(header, "little")
        if size == 0:
            return
        payload = _read(stream, size)
        if len(payload) < size:
            raise EOFError("the pipe ended mid-frame")
        yield pickle.loads(payload)


def _describe(consumer: BackgroundConsumer) -> dict[str, Any]:
    """What the parent may want to know about the hosted consumer (where to connect, what it wrote)."""
    info: dict[str, Any] = {
        "handled": consumer.handled,
        "dropped": dict(consumer.dropped),
        "errors": consumer.errors,
        "busy_s": consumer.busy_s,
    }
    for name in ("url", "port", "path", "recording_id", "frames_written", "frames_shown"):
        value = getattr(consumer, name, None)
        if value is not None:
            info[name] = str(value) if name == "path" else value
    return info


_RUN_SIGNALS = {signal.SIGTERM, signal.SIGINT}  # the run's to take, never its telemetry's


def host(data_fd: int, reply_fd: int) -> None:
    """The child's side: build the consumer the first frame names, feed it every batch that follows.

    It ignores SIGTERM and SIGINT, from birth (its parent starts it with them blocked): they are for
    the run (a supervisor's escalation of an abort is sent to the job's whole process group, a
    Ctrl-C to the terminal's), which then stops and closes its telemetry in order, so that the
    recording of a stopped run is complete. It ends when the
    run closes it or its pipe ends (the run's process has gone, even by SIGKILL); SIGKILL ends it.
    """
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _RUN_SIGNALS)  # blocked from birth: what came is dropped
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    # Below the run it watches: where they compete for a core, the robot's control loop goes first.
    with contextlib.suppress(OSError):
        os.nice(TELEMETRY_NICENESS)
    with open(data_fd, "rb", buffering=PIPE_BYTES) as stream, open(reply_fd, "wb", buffering=0) as reply:
        frames = _frames(stream)
        try:
            factory, args, kwargs = next(frames)
            consumer = _resolve(factory)(*args, **kwargs)
        except Exception as err:
            reply.write(_frame({"error": f"{type(err).__name__}: {err}"}))
            raise
        reply.write(_frame({"info": _describe(consumer)}))
        try:
            for batch in frames:
                for msg in batch:
                    consumer.put(msg)  # waits for room: the pipe and the run's backlog buffer meanwhile
        except EOFError:
            logger.warning("telemetry host: the run's process went away; closing %s", type(consumer).__name__)
        finally:
            consumer.close()
            # A recorder's live stream sends its last part on a thread of its own: let it finish
            # before this process exits (bounded, so a hung viewer never holds up the run's end).
            wait_for_live = getattr(consumer, "wait_for_live", None)
            if wait_for_live is not None:
                wait_for_live(LIVE_DRAIN_S)
            with contextlib.suppress(BrokenPipeError, OSError):  # nobody left to tell
                reply.write(_frame({"info": _describe(consumer)}))


class SubprocessConsumer:
    """A consumer built by ``factory(*args, **kwargs)`` in a child process, fed through ``sink``.

    ``factory`` is a picklable callable or its name (``"package.module:name"``). ``info`` describes
    it (``url`` and ``port`` of a view, ``path`` and ``recording_id`` of a recorder); after
    :meth:`finish` (or :meth:`close`) it also holds the child's final counts (``frames_written``,
    ``frames_shown``, ``dropped``). ``dropped`` counts, by message type, what the run's side
    dropped because the child was behind by more than ``max_backlog_bytes`` besides the pipe's own
    buffer (``pipe_bytes``, at most /proc/sys/fs/pipe-max-size); ``busy_s`` is the CPU time
    :meth:`sink` spent in the run's thread. With ``wait=False`` the constructor returns while the
    child sets up (what is sunk meanwhile is kept for it, see above); :meth:`ready` waits for it.
    A child that cannot build its consumer is logged, its messages are dropped, and ``error`` says
    why: the run goes on.
    """

    def __init__(
        self,
        factory: Factory,
        /,
        *args: Any,
        batch_interval_s: float = 0.1,
        max_batch: int = 2_000,
        max_backlog_bytes: int = 8 << 20,
        pipe_bytes: int = PIPE_BYTES,
        wait: bool = True,
        close_within: float = 60.0,
        **kwargs: Any,
    ) -> None:
        named = factory.rpartition(":")[2] if isinstance(factory, str) else getattr(factory, "__name__", "consumer")
        self.name = f"telemetry-{named}"
        self.dropped: Counter[str] = Counter()
        self.busy_s = 0.0
        self.info: dict[str, Any] = {}
        self.error: str | None = None  # why the child could not build its consumer
        self.close_within = close_within  # close_all's bound for this one (a live view's is short)
        self._batch: list[Message] = []
        self._backlog = bytearray()  # frames the pipe has not taken yet
        self._batch_interval_s = batch_interval_s
        self._max_batch = max_batch
        self._max_backlog = max_backlog_bytes
        self._next_send = 0.0
        self._lock = threading.Lock()  # a sink may be shared by threads (training's evaluation)
        self._start_lock = threading.Lock()  # who reads the child's first reply
        self._closed = False  # no more messages taken (finish() has begun)
        self._reaped = False  # close() has waited for the child's exit
        self._ready = False
        self._child_gone = False
        data_out, self._fd = os.pipe()
        reply_fd, reply_in = os.pipe()
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [_PACKAGE_ROOT, os.environ.get("PYTHONPATH")]))}
        # Born with SIGTERM and SIGINT blocked (a signal mask survives fork and exec): an abort's
        # SIGTERM to the job's process group while the child still starts stays pending, and is
        # dropped once it ignores them (``host``), instead of killing the run's recorder.
        # Blocked in this thread for the moment of the fork only: one sent to the run meanwhile
        # is delivered as it is unblocked.
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, _RUN_SIGNALS)
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-c", _CHILD, str(data_out), str(reply_in)],
                pass_fds=(data_out, reply_in),
                stdin=subprocess.DEVNULL,
                env=env,
            )
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
            os.close(data_out)
            os.close(reply_in)
        self._reply = open(reply_fd, "rb", buffering=0)  # noqa: SIM115 (open as long as the child)
        with contextlib.suppress(OSError):  # a larger pipe absorbs the child's pauses
            fcntl.fcntl(self._fd, _F_SETPIPE_SZ, pipe_bytes)
        first = memoryview(_frame((factory, args, kwargs)))  # what to build, before any batch
        while first:  # a blocking write: the child reads it first thing
            first = first[os.write(self._fd, first) :]
        os.set_blocking(self._fd, False)
        if wait:
            self.ready()

    def _reply_within(self, timeout: float) -> dict[str, Any] | None:
        if not select.select([self._reply], [], [], max(timeout, 0.0))[0]:
            return None
        try:
            return next(_frames(self._reply))
        except (EOFError, StopIteration):
            self.process.wait(timeout=5)
            return {"error": f"it exited with code {self.process.returncode}"}

    def _check_started(self, timeout: float) -> bool:
        """Take the child's first reply if it comes within ``timeout``; True once it is known."""
        if self._ready or self.error is not None:
            return True
        reply = self._reply_within(timeout)
        if reply is None:
            return False
        if "error" in reply:
            self.error = str(reply["error"])
            self._child_gone = True
            logger.warning("%s could not build its consumer (%s); the run goes on without it", self.name, self.error)
        else:
            self.info = reply["info"]
            self._ready = True
        return True

    def ready(self, timeout: float = _START_TIMEOUT_S) -> SubprocessConsumer:
        """Wait until the child has built its consumer (``info`` is then filled in); raises
        RuntimeError if it could not (within ``timeout`` seconds: it is then killed). Several
        consumers start at once when made with ``wait=False`` and their set-up (imports, meshes)
        overlaps; the run need not wait for any of them."""
        with self._start_lock:
            if not self._check_started(timeout):
                self.error = f"it did not start within {timeout:.0f} s"
                self._child_gone = True
                self.process.kill()
        if self.error is not None:
            raise RuntimeError(f"the telemetry process could not build its consumer: {self.error}")
        return self

    # -- the run's side ---------------------------------------------------------------------------
    def sink(self, msg: Message, /) -> None:
        """Take one message; returns at once (it is dropped rather than waited for, see above)."""
        with self._lock:
            if self._closed:
                return
            self._batch.append(msg)
            if (
                not isinstance(msg, TelemetryMessage)
                or len(self._batch) >= self._max_batch
                or time.monotonic() >= self._next_send
            ):
                self._send()

    __call__ = sink

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def _send(self) -> None:
        start = time.thread_time()
        batch, self._batch = self._batch, []
        self._next_send = time.monotonic() + self._batch_interval_s
        if not self._ready and self._start_lock.acquire(blocking=False):  # has the child started? (no wait)
            try:
                self._check_started(0.0)
            finally:
                self._start_lock.release()
        self._drain()
        if self._child_gone:
            self._drop(batch)
        else:
            if len(self._backlog) > self._max_backlog:  # the child is behind: keep all but the frames
                kept: list[Message] = [msg for msg in batch if not isinstance(msg, TelemetryMessage)]
                self._drop([msg for msg in batch if isinstance(msg, TelemetryMessage)])
                batch = kept
            if batch:
                self._backlog += _frame(batch)
                self._drain()
        self.busy_s += time.thread_time() - start

    def _drain(self) -> None:
        """Write what the pipe takes now."""
        while self._backlog and not self._child_gone:
            try:
                written = os.write(self._fd, self._backlog)
            except BlockingIOError:
                return
            except OSError as err:  # the child died: the run goes on without it
                logger.warning("%s: the telemetry process went away (%s); dropping its messages", self.name, err)
                self._child_gone = True
                self._backlog.clear()
                return
            del self._backlog[:written]

    def _drop(self, batch: list[Message]) -> None:
        for msg in batch:
            self.dropped[msg.type] += 1

    # -- closing ----------------------------------------------------------------------------------
    def finish(self, timeout: float = 60.0) -> None:
        """Write what is left and tell the child the run is over; returns once its consumer has
        closed (a recorder's file is then complete, footer and all) and said so, while the child's
        interpreter still exits (half a second more): :meth:`close` waits for that too."""
        deadline = time.monotonic() + timeout
        if not self._closed:
            with contextlib.suppress(RuntimeError):  # it never started (logged): nothing to finish
                # A run shorter than the child's start waits for it here, at its end (within the
                # close's bound: a child still starting after it is killed).
                self.ready(timeout)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._batch:
                self._send()
        self._backlog += _END
        while self._backlog and not self._child_gone:
            self._drain()
            if self._backlog and not select.select([], [self._fd], [], max(deadline - time.monotonic(), 0))[1]:
                logger.warning("%s: the telemetry process takes no more; stopping it", self.name)
                break
        os.close(self._fd)
        reply = self._reply_within(deadline - time.monotonic())
        if reply is not None and "info" in reply:
            self.info.update(reply["info"])

    def close(self, timeout: float = 60.0) -> None:
        """:meth:`finish`, then wait for the child to exit (at most ``timeout`` seconds in all; a
        child that has not exited by then is killed)."""
        deadline = time.monotonic() + timeout
        self.finish(timeout)
        if self._reaped:
            return
        self._reaped = True
        try:
            self.process.wait(timeout=max(deadline - time.monotonic(), 1.0))
        except subprocess.TimeoutExpired:
            logger.warning("%s still running %.0f s after its close began; killing it", self.name, timeout)
            self.process.kill()
            self.process.wait(timeout=5)
        self._reply.close()
        if self.dropped_total:
            why = "it never started" if self.error is not None else "child behind"
            logger.info("%s dropped %d messages (%s): %s", self.name, self.dropped_total, why, self.dropped)

    def __enter__(self) -> SubprocessConsumer:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def close_all(consumers: list[SubprocessConsumer], timeout: float = 60.0) -> None:
    """Close several consumers side by side (each child finishes its file or stops its server in
    about a second: together that is a second, not one per child), each within ``timeout`` or its
    own ``close_within``, whichever is shorter."""
    closers = [
        threading.Thread(
            target=consumer.close, args=(min(timeout, consumer.close_within),), name=f"close-{consumer.name}"
        )
        for consumer in consumers
    ]
    for closer in closers:
        closer.start()
    for closer in closers:
        closer.join()
