"""A consumer of a run's messages that never holds up the run feeding it.

``sink(msg)`` only puts the message on a bounded queue and returns; a background thread takes
messages off in batches and hands them to ``handle``. When the queue is full (a stalled writer, a
slow viewer) the message is dropped and counted: the run loses frames, never time.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from typing import Any

from workflows.messages import Message
from workflows.protocols import Sink

logger = logging.getLogger(__name__)

_CLOSE = object()  # wakes the worker for its last batch


class BackgroundConsumer:
    """Bounded queue + worker thread; subclasses implement :meth:`handle` (and :meth:`tick`).

    ``handle(batch)`` gets the messages in the order they were sunk, up to ``max_batch`` at once,
    at most once every ``batch_interval_s`` (messages gather in the queue meanwhile: fewer, larger
    batches cost the run's interpreter less). ``tick()`` runs on the worker about every ``tick_s``
    seconds, also when no message comes (for periodic flushes). Exceptions in either are logged, not
    raised: telemetry must not end a run.
    """

    def __init__(
        self,
        *,
        name: str,
        max_queue: int = 10_000,
        max_batch: int = 2_000,
        tick_s: float = 0.5,
        batch_interval_s: float = 0.0,
    ) -> None:
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=max_queue)
        self._max_batch = max_batch
        self._tick_s = tick_s
        self._batch_interval_s = batch_interval_s
        self.dropped: Counter[str] = Counter()  # message type -> frames dropped because the queue was full
        self.handled = 0
        self.errors = 0
        self.busy_s = 0.0  # CPU seconds the worker spent handling and ticking
        self._closed = False
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)
        self._started = False

    def start(self) -> None:
        if not self._started:
            self._started = True
            self._thread.start()

    # -- producer side (the run's thread) ---------------------------------------------------------
    def sink(self, msg: Message, /) -> None:
        """Queue one message; returns at once (drops it when the queue is full or closed)."""
        if self._closed:
            return
        try:
            self._queue.put_nowait(msg)
        except queue.Full:
            self.dropped[msg.type] += 1

    __call__ = sink

    def put(self, msg: Message) -> None:
        """Queue one message, waiting for room: for a host with a buffer of its own before this one
        (a telemetry process reading its pipe), where waiting holds up nobody's run."""
        if not self._closed:
            self._queue.put(msg)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def close(self, timeout: float = 30.0) -> None:
        """Handle what is queued, then stop the worker (waits at most ``timeout`` seconds)."""
        if self._closed:
            return
        self._closed = True
        if self._started:
            deadline = time.monotonic() + timeout
            while True:
                try:
                    self._queue.put(_CLOSE, timeout=0.1)
                    break
                except queue.Full:
                    if not self._thread.is_alive() or time.monotonic() > deadline:
                        break
            self._thread.join(max(deadline - time.monotonic(), 0.0))
            if self._thread.is_alive():
                logger.warning("%s did not finish within %.0f s; leaving it behind", self._thread.name, timeout)
                return
        self._finish()
        if self.dropped_total:
            logger.info("%s dropped %d messages (queue full): %s", self._thread.name, self.dropped_total, self.dropped)

    def __enter__(self) -> BackgroundConsumer:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- consumer side (the worker thread) --------------------------------------------------------
    def handle(self, batch: list[Message]) -> None:
        raise NotImplementedError

    def tick(self) -> None:
        """Periodic work on the worker thread (flushing); nothing by default."""

    def _finish(self) -> None:
        """Last work after the worker stopped (finalise files, stop servers); nothing by default."""

    def _work(self) -> None:
        next_tick = time.monotonic() + self._tick_s
        next_batch = 0.0
        running = True
        while running:
            pause = next_batch - time.monotonic()
            if pause > 0:  # let messages gather (a tick waits at most this long too)
                time.sleep(pause)
            batch: list[Message] = []
            try:
                item = self._queue.get(timeout=max(next_tick - time.monotonic(), 0.001))
            except queue.Empty:
                item = None
            while item is not None:
                if item is _CLOSE:
                    running = False
                    break
                batch.append(item)
                if len(batch) >= self._max_batch:
                    break
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    item = None
            if batch:
                self._guarded(self.handle, batch)
                self.handled += len(batch)
                # A full batch: more is waiting (a consumer catching up after a late start), take it now.
                next_batch = time.monotonic() + (self._batch_interval_s if len(batch) < self._max_batch else 0.0)
            if time.monotonic() >= next_tick or not running:
                self._guarded(self.tick)
                next_tick = time.monotonic() + self._tick_s

    def _guarded(self, fn: Callable[..., None], *args: Any) -> None:
        start = time.thread_time()
        try:
            fn(*args)
        except Exception:
            self.errors += 1
            if self.errors <= 3:  # the first few in full; a broken viewer must not flood the log
                logger.exception("%s failed on a batch; the run goes on", self._thread.name)
        finally:
            self.busy_s += time.thread_time() - start


def feed(consumer: Sink, messages: Iterable[Message]) -> None:
    """Pass recorded messages (e.g. a job's ``messages.jsonl``) to a consumer, in order."""
    for msg in messages:
        consumer(msg)
