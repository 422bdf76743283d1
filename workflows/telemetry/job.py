"""The telemetry of one run as the service starts it: a Rerun recording (file, and the service's
live viewer when there is one) and a viser view, each hosted in a child process so the run's own
interpreter only batches messages into pipes (no thread of its own: see subprocess_host).

Configured by the environment the service gives the worker: ``SCRAPELAB_RERUN_GRPC`` (the live
viewer's gRPC proxy URL), ``SCRAPELAB_VISER_HOST`` and ``SCRAPELAB_VISER_PORT`` (where the 3D view
listens). Without them a run still writes its recording.

The run starts at once: the children import rerun and viser and set up in the background while
the run's first messages wait for them, in their pipes and a bounded backlog (about 30 000 frames:
some 50 s of a simulated run, where a child starts in one or two), and the recording still holds
the run from its first frame. This module imports neither rerun nor viser.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from workflows import job_environ
from workflows.messages import Message, TelemetryMessage
from workflows.protocols import Sink, fan_out
from workflows.telemetry.scene import ScrapeScene
from workflows.telemetry.subprocess_host import RECORDER, VIEW, SubprocessConsumer, close_all

logger = logging.getLogger(__name__)

RECORDING = "recording.rrd"
LIVE_FRAMES_PER_S = 30.0
# How long a live view may take to close at the run's end (a viser view stops its server in a
# second or so, a live Rerun stream drains for at most LIVE_DRAIN_S) before it is killed: it is a
# preview, the recording holds the whole run, and the worker must exit well within the supervisor's
# patience (server/jobs/supervisor.py LINGER_S) whatever a loaded machine does to a viewer's start.
LIVE_CLOSE_S = 10.0


class RunTelemetry:
    """The run's sink (call it with each message) over its recording and its live views.

    :meth:`finish_recording` closes the recording alone: ``recording.rrd`` is then complete, with
    its footer, while the live views still show the end of the run. They close with the ``with``
    block (a viser view takes a second or more to stop its server), each within LIVE_CLOSE_S.
    """

    def __init__(self, recording: SubprocessConsumer, live: list[SubprocessConsumer]) -> None:
        self._recording = recording
        self._live = live
        previews = thinned(fan_out(consumer.sink for consumer in live), LIVE_FRAMES_PER_S)
        self._send = fan_out([recording.sink, previews])

    def __call__(self, msg: Message, /) -> None:
        self._send(msg)  # after finish_recording, to the live views only

    def finish_recording(self) -> None:
        """Write what is left of the recording and close its file (waits for that: a few tenths of
        a second, or, after a run shorter than its start, until the recorder has started and written
        it all; its process exits meanwhile, and :meth:`close` waits for it). Raises RuntimeError if
        the recorder could not start: the run has no recording."""
        self._recording.finish()
        if self._recording.error is not None:
            raise RuntimeError(f"the run's recording could not be written: {self._recording.error}")

    def close(self) -> None:
        close_all([self._recording, *self._live])


@contextlib.contextmanager
def run_telemetry(
    scene: ScrapeScene, run_dir: Path, name: str, recording_id: str | None = None
) -> Iterator[RunTelemetry]:
    """A sink for the run's messages: recording (always) and live views (where configured).

    Returns at once (the telemetry processes start in the background, see the module's doc)."""
    options: dict[str, Any] = {"name": name}
    if recording_id:
        options["recording_id"] = recording_id
    # The file gets every frame; the live views a preview of at most LIVE_FRAMES_PER_S, which is
    # all a screen shows and keeps their cost off the run (a simulated run is 15x real time).
    recording = SubprocessConsumer(RECORDER, run_dir / RECORDING, scene=scene, wait=False, **options)
    live: list[SubprocessConsumer] = []
    try:
        grpc_url = job_environ.get("SCRAPELAB_RERUN_GRPC")
        if grpc_url:
            live.append(
                SubprocessConsumer(
                    RECORDER, None, scene=scene, grpc_url=grpc_url, wait=False, close_within=LIVE_CLOSE_S, **options
                )
            )
        port = job_environ.get("SCRAPELAB_VISER_PORT")
        if port:  # a 3D view is a convenience: one that cannot start is logged, and the run goes on
            host = job_environ.get("SCRAPELAB_VISER_HOST", "127.0.0.1")
            live.append(
                SubprocessConsumer(VIEW, scene, host=host, port=int(port), wait=False, close_within=LIVE_CLOSE_S)
            )
    except BaseException:
        close_all([recording, *live])
        raise
    telemetry = RunTelemetry(recording, live)
    try:
        yield telemetry
    finally:
        telemetry.close()


def thinned(sink: Sink, frames_per_s: float) -> Sink:
    """``sink`` with telemetry frames at most ``frames_per_s`` a second of wall-clock (the rest as is)."""
    period = 1.0 / frames_per_s
    last = float("-inf")

    def send(msg: Message, /) -> None:
        nonlocal last
        if isinstance(msg, TelemetryMessage):
            now = time.monotonic()
            if now - last < period:
                return
            last = now
        sink(msg)

    return send
