"""Live telemetry and replay of scraping runs and evaluation episodes: a Rerun recording (file and
gRPC stream) and a viser 3D view, both fed the protocol's messages through a non-blocking sink.

    recorder = recorder_for_scrape(params, job_dir / "recording.rrd", grpc_url="rerun+http://127.0.0.1:9876/proxy")
    view = view_for_scrape(params, port=8081)
    run_scrape(params, sink=protocol_sink, telemetry=fan_out(recorder.sink, view.sink))
    recorder.close(); view.close()

Either can run in a child process instead, off the run's interpreter:
``SubprocessConsumer(recorder_for_scrape, params, path, grpc_url=...)``. Replay of a finished job:
``replay_for_scrape(params, load_messages(job_dir / "messages.jsonl"), port=8082)``.
"""

from workflows.telemetry.consumer import BackgroundConsumer, fan_out, feed
from workflows.telemetry.evaluation_feed import EvaluationFeed
from workflows.telemetry.messages import load_messages
from workflows.telemetry.rerun_recording import RerunRecorder, recorder_for_scrape
from workflows.telemetry.scene import ScrapeScene
from workflows.telemetry.subprocess_host import SubprocessConsumer
from workflows.telemetry.viser_view import ViserReplay, ViserView, replay_for_scrape, view_for_scrape

__all__ = [
    "BackgroundConsumer",
    "EvaluationFeed",
    "RerunRecorder",
    "ScrapeScene",
    "SubprocessConsumer",
    "ViserReplay",
    "ViserView",
    "fan_out",
    "feed",
    "load_messages",
    "recorder_for_scrape",
    "replay_for_scrape",
    "view_for_scrape",
]
