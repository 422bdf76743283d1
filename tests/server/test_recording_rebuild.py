"""A scraping run whose worker ended before its recorder had written anything (the recorder starts
in the background, so that it never delays the run) still gets a recording, rebuilt from its
messages once the worker has gone."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from server.jobs import channel
from server.rerun_command import RERUN, rerun_environ
from server.telemetry import finalize_recording
from tests.telemetry.conftest import column, temporal_rows, tiny_params
from workflows.messages import EventMessage, TelemetryMessage, to_wire
from workflows.scraping.runner import run_scrape


def killed_before_its_recorder_started(run_dir: Path) -> list[TelemetryMessage]:
    """A job directory as such a worker leaves it: job.json and messages.jsonl, no recording."""
    params = tiny_params()
    channel.write_job_file(run_dir, "abc123", "scrape", params.model_dump(mode="json", by_alias=True))
    writer = channel.MessageWriter(run_dir, telemetry_hz=1e9)  # every frame, as a recording would have it
    sent: list[TelemetryMessage] = []

    def sink(msg: object) -> None:
        writer(msg)  # type: ignore[arg-type]
        if isinstance(msg, TelemetryMessage):
            sent.append(msg)

    run_scrape(params, sink=sink)
    writer.close()
    return sent


def test_a_run_killed_before_its_recorder_started_gets_a_recording_from_its_messages(tmp_path: Path) -> None:
    run_dir = tmp_path / "abc123"
    sent = killed_before_its_recorder_started(run_dir)
    assert not (run_dir / "recording.rrd").exists()

    note = finalize_recording(run_dir)
    assert note is not None and "never written" in note and f"{len(sent)} telemetry frames" in note, note
    recording = run_dir / "recording.rrd"
    verified = subprocess.run([str(RERUN), "rrd", "verify", str(recording)], env=rerun_environ(), capture_output=True)
    assert verified.returncode == 0, verified.stderr[-2000:]
    forces = column(recording, "/force", "Scalars:scalars")
    assert sorted(forces) == [frame.step for frame in sent]  # every frame the job's messages held
    assert temporal_rows(recording)["/log/events"] >= 4  # its events too (tools taken and returned...)
    assert finalize_recording(run_dir) is None  # once rebuilt, it is a recording like any other
    assert [p.name for p in run_dir.iterdir() if p.name.startswith(".")] == []


def test_nothing_is_rebuilt_for_a_run_with_no_telemetry_or_a_job_of_another_kind(tmp_path: Path) -> None:
    early = tmp_path / "early"
    channel.write_job_file(early, "early", "scrape", tiny_params().model_dump(mode="json", by_alias=True))
    (early / channel.MESSAGES).write_text(
        json.dumps(to_wire(EventMessage(kind="tool_taken", message="scraper taken from its holder"))) + "\n"
    )
    assert finalize_recording(early) is None and not (early / "recording.rrd").exists()
    training = tmp_path / "training"
    channel.write_job_file(training, "training", "train", {})
    (training / channel.MESSAGES).write_text("")
    assert finalize_recording(training) is None and not (training / "recording.rrd").exists()
