"""A job's telemetry never delays its run: the telemetry processes start in the background, and the
recording still holds the run from its first frame."""

import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.telemetry.conftest import column, temporal_rows, tiny_params, tiny_scene
from workflows.scraping.runner import run_scrape
from workflows.telemetry import job
from workflows.telemetry import rerun_layout as paths
from workflows.telemetry.rerun_recording import RerunRecorder
from workflows.telemetry.subprocess_host import SubprocessConsumer

GATE = "SCRAPELAB_TEST_TELEMETRY_GATE"


def gated_recorder(*args, **kwargs) -> RerunRecorder:
    """A recorder that starts only once the file named by $SCRAPELAB_TEST_TELEMETRY_GATE exists: a
    telemetry process slower to start than the whole run (a loaded machine, a cold disk)."""
    gate = Path(os.environ[GATE])
    while not gate.exists():
        time.sleep(0.02)
    return RerunRecorder(*args, **kwargs)


def broken_view(*args, **kwargs) -> RerunRecorder:
    raise OSError("address already in use")


def test_a_recorder_that_starts_after_the_run_has_ended_still_records_it_from_its_first_frame(tmp_path, monkeypatch):
    gate = tmp_path / "gate"
    monkeypatch.setenv(GATE, str(gate))
    path = tmp_path / "recording.rrd"
    # A small pipe: most of the run waits in the run's own (bounded) backlog, not the pipe.
    recorder = SubprocessConsumer(gated_recorder, path, scene=tiny_scene(), wait=False, pipe_bytes=4096)
    summary = run_scrape(tiny_params(), telemetry=recorder.sink)
    assert recorder.info == {} and recorder.process.poll() is None  # the run never waited for it
    gate.touch()
    recorder.close()
    steps = summary["control_steps"]
    assert recorder.dropped_total == 0 and recorder.info["frames_written"] == steps
    assert temporal_rows(path)[paths.FORCE] == steps
    assert sorted(column(path, paths.FORCE, "Scalars:scalars")) == list(range(1, steps + 1))


def test_a_job_s_run_starts_before_its_telemetry_processes_are_up(tmp_path, monkeypatch):
    gate = tmp_path / "gate"
    monkeypatch.setenv(GATE, str(gate))
    monkeypatch.setattr(job, "RECORDER", f"{__name__}:gated_recorder")
    monkeypatch.delenv("SCRAPELAB_RERUN_GRPC", raising=False)
    monkeypatch.delenv("SCRAPELAB_VISER_PORT", raising=False)
    with job.run_telemetry(tiny_scene(), tmp_path, name="tiny run", recording_id="tiny") as telemetry:
        summary = run_scrape(tiny_params(), telemetry=telemetry)
        assert not (tmp_path / job.RECORDING).exists()  # the recorder has not even started
        gate.touch()
        telemetry.finish_recording()
        assert temporal_rows(tmp_path / job.RECORDING)[paths.FORCE] == summary["control_steps"]


def test_a_live_view_that_cannot_start_is_logged_and_the_run_goes_on(tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(job, "VIEW", f"{__name__}:broken_view")
    monkeypatch.setenv("SCRAPELAB_VISER_PORT", "8099")
    monkeypatch.delenv("SCRAPELAB_RERUN_GRPC", raising=False)
    with caplog.at_level(logging.WARNING), job.run_telemetry(tiny_scene(), tmp_path, name="tiny run") as telemetry:
        summary = run_scrape(tiny_params(), telemetry=telemetry)
        telemetry.finish_recording()
    assert summary["state"] == "succeeded"
    assert temporal_rows(tmp_path / job.RECORDING)[paths.FORCE] == summary["control_steps"]
    assert "address already in use" in caplog.text


def test_importing_a_job_s_telemetry_loads_neither_rerun_nor_viser():
    code = (
        "import json, sys; import workflows.telemetry, workflows.telemetry.job; "
        "print(json.dumps(sorted(m for m in ('rerun', 'viser', 'trimesh', 'torch') if m in sys.modules)))"
    )
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert json.loads(loaded.stdout) == []


def test_a_run_aborted_by_its_operator_ends_aborted_whatever_became_of_its_recorder(tmp_path: Path) -> None:
    """The recorder could not write (here: its path is a directory; under load, it was a recorder
    killed as it started): the run still ends as the operator asked, and reports it; the service
    rebuilds the recording from the run's messages."""
    from workflows.jobs import run_scrape_job
    from workflows.protocols import CommandQueue

    (tmp_path / job.RECORDING).mkdir()
    commands = CommandQueue()
    commands.put("abort", by="olive")
    reported: list[dict[str, object]] = []
    outcome = run_scrape_job(
        tmp_path, tiny_params().model_dump(mode="json"), lambda _msg: None, commands, reported.append
    )
    assert outcome["state"] == "aborted" and outcome["reason"] == "aborted by olive", outcome
    assert [r["state"] for r in reported] == ["aborted"]


def test_a_finished_run_whose_recording_could_not_be_written_fails_saying_so(tmp_path: Path) -> None:
    from workflows.jobs import run_scrape_job
    from workflows.protocols import CommandQueue

    (tmp_path / job.RECORDING).mkdir()
    with pytest.raises(RuntimeError, match="the run's recording could not be written"):
        run_scrape_job(tmp_path, tiny_params().model_dump(mode="json"), lambda _msg: None, CommandQueue(), print)
