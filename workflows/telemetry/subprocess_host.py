"""Any consumer of protocol messages, hosted in a child process.

The run's interpreter then only queues messages and, every ``batch_interval_s``, pickles a batch
down a pipe; encoding the recording or drawing the scene takes none of its time (the interpreter
lock is per process). The child is started with ``spawn`` (no forked copy of a simulation) and
builds the consumer itself from a picklable factory, e.g.::

    recorder = SubprocessConsumer(recorder_for_scrape, params, job_dir / "recording.rrd", grpc_url=url)
    view = SubprocessConsumer(view_for_scrape, params, port=8081)
    view.info["url"]  # where browsers connect

If the parent dies (even by SIGKILL) the child reads the end of the pipe and closes its consumer:
the recording then even gets its footer.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from workflows.telemetry.consumer import BackgroundConsumer, Message

logger = logging.getLogger(__name__)

_START_TIMEOUT_S = 60.0
TELEMETRY_NICENESS = 5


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


def _host(
    conn: Connection, factory: Callable[..., BackgroundConsumer], args: tuple[Any, ...], kwargs: dict[str, Any]
) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    # Below the run it watches: where they compete for a core, the robot's control loop goes first.
    with contextlib.suppress(OSError):
        os.nice(TELEMETRY_NICENESS)
    try:
        consumer = factory(*args, **kwargs)
    except Exception as err:
        conn.send({"error": f"{type(err).__name__}: {err}"})
        raise
    conn.send({"info": _describe(consumer)})
    try:
        while True:
            try:
                batch = conn.recv()
            except EOFError:  # the parent is gone: finish what came
                logger.warning("telemetry host: the run's process went away; closing %s", type(consumer).__name__)
                break
            if batch is None:
                break
            for msg in batch:
                consumer.sink(msg)
    finally:
        consumer.close()
        with contextlib.suppress(BrokenPipeError, OSError):  # nobody left to tell
            conn.send({"info": _describe(consumer)})


class SubprocessConsumer(BackgroundConsumer):
    """A consumer built by ``factory(*args, **kwargs)`` in a child process, fed through ``sink``.

    ``info`` describes it (``url`` and ``port`` of a view, ``path`` and ``recording_id`` of a
    recorder); after :meth:`close` it also holds the child's final counts (``frames_written``,
    ``frames_shown``, ``dropped``).
    """

    def __init__(
        self,
        factory: Callable[..., BackgroundConsumer],
        /,
        *args: Any,
        batch_interval_s: float = 0.1,
        max_queue: int = 10_000,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            name=f"telemetry-pipe-{getattr(factory, '__name__', 'consumer')}",
            max_queue=max_queue,
            tick_s=1.0,
            batch_interval_s=batch_interval_s,
        )
        context = multiprocessing.get_context("spawn")
        self._conn, child = context.Pipe()
        self.process = context.Process(
            target=_host, args=(child, factory, args, kwargs), name=self._thread.name, daemon=True
        )
        self.process.start()
        child.close()
        if not self._conn.poll(_START_TIMEOUT_S):
            self.process.kill()
            raise RuntimeError(f"the telemetry process did not start within {_START_TIMEOUT_S:.0f} s")
        reply = self._conn.recv()
        if "error" in reply:
            self.process.join(timeout=5)
            raise RuntimeError(f"the telemetry process could not build its consumer: {reply['error']}")
        self.info: dict[str, Any] = reply["info"]
        self.start()

    def handle(self, batch: list[Message]) -> None:
        self._conn.send(batch)

    def _finish(self) -> None:
        try:
            self._conn.send(None)
            if self._conn.poll(60.0):
                self.info.update(self._conn.recv()["info"])
        except (BrokenPipeError, EOFError, OSError) as err:
            logger.warning("telemetry process ended early: %s", err)
        self.process.join(timeout=30)
        if self.process.is_alive():
            logger.warning("telemetry process still running after close; killing it")
            self.process.kill()
        self._conn.close()
