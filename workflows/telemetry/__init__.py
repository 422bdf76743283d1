"""Live telemetry and replay of scraping runs and evaluation episodes: a Rerun recording (file and
gRPC stream) and a viser 3D view, both fed a run's typed messages through a non-blocking sink.

A job's telemetry, as the edge (``workflows/jobs.py``) wires it: the recorder and the views run in
child processes that start in the background, so the run starts at once::

    with run_telemetry(ScrapeScene.for_run(params), run_dir, name="scrape 42") as telemetry:
        run_scrape(params, sink=sink, telemetry=telemetry)
        telemetry.finish_recording()

In the run's own process instead (a test, a notebook)::

    recorder = RerunRecorder(run_dir / "recording.rrd", scene=ScrapeScene.for_run(params))
    view = ViserView(ScrapeScene.for_run(params), port=8081)
    run_scrape(params, telemetry=fan_out([recorder.sink, view.sink]))  # workflows.protocols.fan_out
    recorder.close(); view.close()

Replay of a finished job: ``ViserReplay(load_messages(run_dir / "messages.jsonl"), scene, port=8082)``.

The names below are loaded when first used: importing this package loads neither rerun nor viser.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from workflows.telemetry.consumer import BackgroundConsumer, feed
    from workflows.telemetry.evaluation_feed import EvaluationFeed
    from workflows.telemetry.job import RunTelemetry, run_telemetry
    from workflows.telemetry.messages import load_messages
    from workflows.telemetry.rerun_recording import RerunRecorder
    from workflows.telemetry.scene import ScrapeScene
    from workflows.telemetry.subprocess_host import SubprocessConsumer
    from workflows.telemetry.viser_view import ViserReplay, ViserView

_WHERE = {
    "BackgroundConsumer": "consumer",
    "feed": "consumer",
    "EvaluationFeed": "evaluation_feed",
    "RunTelemetry": "job",
    "run_telemetry": "job",
    "load_messages": "messages",
    "RerunRecorder": "rerun_recording",
    "ScrapeScene": "scene",
    "SubprocessConsumer": "subprocess_host",
    "ViserReplay": "viser_view",
    "ViserView": "viser_view",
}

__all__ = [
    "BackgroundConsumer",
    "EvaluationFeed",
    "RerunRecorder",
    "RunTelemetry",
    "ScrapeScene",
    "SubprocessConsumer",
    "ViserReplay",
    "ViserView",
    "feed",
    "load_messages",
    "run_telemetry",
]


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
