"""The telemetry of one run as the service starts it: a Rerun recording (file, and the service's
live viewer when there is one) and a viser view, each hosted in a child process so the run's own
interpreter only batches messages into pipes (no thread of its own: see subprocess_host).

Configured by the environment the service gives the worker: ``SCRAPELAB_RERUN_GRPC`` (the live
viewer's gRPC proxy URL), ``SCRAPELAB_VISER_HOST`` and ``SCRAPELAB_VISER_PORT`` (where the 3D view
listens). Without them a run still writes its recording.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from workflows.scraping.params import ScrapeParams
from workflows.scraping.protocol import Sink
from workflows.telemetry.consumer import fan_out
from workflows.telemetry.rerun_recording import recorder_for_scrape
from workflows.telemetry.subprocess_host import SubprocessConsumer, close_all
from workflows.telemetry.viser_view import view_for_scrape

logger = logging.getLogger(__name__)

RECORDING = "recording.rrd"
LIVE_FRAMES_PER_S = 30.0


class RunTelemetry:
    """The run's sink (call it with each message) over its recording and its live views.

    :meth:`finish_recording` closes the recording alone: ``recording.rrd`` is then complete, with
    its footer, while the live views still show the end of the run. They close with the ``with``
    block (a viser view takes a second or more to stop its server).
    """

    def __init__(self, recording: SubprocessConsumer, live: list[SubprocessConsumer]) -> None:
        self._recording = recording
        self._live = live
        self._send = fan_out(recording.sink, thinned(fan_out(*(consumer.sink for consumer in live)), LIVE_FRAMES_PER_S))

    def __call__(self, msg: dict[str, Any]) -> None:
        self._send(msg)  # after finish_recording, to the live views only

    def finish_recording(self) -> None:
        """Write what is left of the recording and close its file (waits for that: a few tenths of
        a second; its process exits meanwhile, and :meth:`close` waits for it)."""
        self._recording.finish()

    def close(self) -> None:
        close_all([self._recording, *self._live])


@contextlib.contextmanager
def run_telemetry(
    params: ScrapeParams, run_dir: Path, name: str, recording_id: str | None = None
) -> Iterator[RunTelemetry]:
    """A sink for the run's messages: recording (always) and live views (where configured)."""
    options: dict[str, Any] = {"name": name}
    if recording_id:
        options["recording_id"] = recording_id
    # The file gets every frame; the live views a preview of at most LIVE_FRAMES_PER_S, which is
    # all a screen shows and keeps their cost off the run (a simulated run is 15x real time).
    # The children start at once and set up side by side (imports, meshes): a job waits for the
    # slowest, not for the sum.
    recording = SubprocessConsumer(recorder_for_scrape, params, run_dir / RECORDING, wait=False, **options)
    live: list[SubprocessConsumer] = []
    grpc_url = os.environ.get("SCRAPELAB_RERUN_GRPC")
    if grpc_url:
        live.append(SubprocessConsumer(recorder_for_scrape, params, None, grpc_url=grpc_url, wait=False, **options))
    port = os.environ.get("SCRAPELAB_VISER_PORT")
    view: SubprocessConsumer | None = None
    if port:
        host = os.environ.get("SCRAPELAB_VISER_HOST", "127.0.0.1")
        view = SubprocessConsumer(view_for_scrape, params, host=host, port=int(port), wait=False)
    try:
        recording.ready()
        for consumer in live:
            consumer.ready()
    except BaseException:
        close_all([recording, *live, *([view] if view else [])])
        raise
    if view is not None:
        try:
            live.append(view.ready())
        except RuntimeError as err:  # a 3D view is a convenience: the run goes on without it
            logger.warning("no viser view: %s", err)
    telemetry = RunTelemetry(recording, live)
    try:
        yield telemetry
    finally:
        telemetry.close()


def thinned(sink: Sink, frames_per_s: float) -> Sink:
    """``sink`` with telemetry frames at most ``frames_per_s`` a second of wall-clock (the rest as is)."""
    period = 1.0 / frames_per_s
    last = float("-inf")

    def send(msg: dict[str, Any]) -> None:
        nonlocal last
        if msg.get("type") == "telemetry":
            now = time.monotonic()
            if now - last < period:
                return
            last = now
        sink(msg)

    return send


def scene_params(env_kwargs: dict[str, Any]) -> ScrapeParams:
    """The scene of an evaluation's or a training run's environment, for its recording."""
    return ScrapeParams.model_validate({k: env_kwargs[k] for k in ("vial", "scraper", "powder") if k in env_kwargs})
