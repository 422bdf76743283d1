"""``scrapelab scrape`` in a terminal is wired as a service job is: it leaves a Rerun recording."""

import json
import subprocess

import pytest
from rerun.chunk import RrdReader

from tests.cli.conftest import run_cli
from tests.telemetry.conftest import RERUN_BINARY, rerun_env, temporal_rows
from workflows.telemetry import rerun_layout as paths

# The terminal commands, as processes.
pytestmark = pytest.mark.process


def test_a_terminal_run_leaves_a_recording_that_rerun_reads(tmp_path):
    out = tmp_path / "run"
    flags = ["--policy", "scripted", "--regions", "2", "--passes", "1", "--force-limit", "25", "--out", str(out)]
    done = run_cli("scrape", *flags)
    assert done.returncode == 0, done.stderr
    recording = out / "recording.rrd"
    assert str(recording) in done.stdout  # the person is told where it is
    summary = json.loads((out / "summary.json").read_text())
    # Every control step of the run is in the file, with the force the run measured, and its events.
    rows = temporal_rows(recording)
    assert rows[paths.FORCE] == summary["control_steps"] > 0
    assert rows[paths.EVENT_LOG] == len(summary["events"])
    ended = f"result: succeeded ({summary['reason']}), powder recovered {summary['powder_recovered']}"
    assert state_log(recording)[-1].startswith(ended)  # and how it ended
    verified = subprocess.run(
        [RERUN_BINARY, "rrd", "verify", recording], env=rerun_env(tmp_path), capture_output=True, text=True, timeout=120
    )
    assert verified.returncode == 0, verified.stderr


def state_log(recording) -> list[str]:
    texts = []
    for chunk in RrdReader(recording).stream().to_chunks():
        if chunk.entity_path == paths.STATE_LOG and not chunk.is_static:
            batch = chunk.to_record_batch()
            for row in batch.column(batch.schema.get_field_index("TextLog:text")).to_pylist():
                texts += [str(text) for text in row or []]
    return texts


def test_a_terminal_evaluation_with_out_leaves_its_result_and_its_episodes_recording(tmp_path):
    out = tmp_path / "evaluation"
    done = run_cli("evaluate", "--model", "default", "--episodes", "2", "--out", str(out), timeout=300)
    assert done.returncode == 0, done.stderr
    printed = json.loads(done.stdout.strip().splitlines()[-1])
    result = json.loads((out / "result.json").read_text())
    assert result["success_rate"] == printed["success_rate"] and len(result["per_episode"]) == 2
    rows = temporal_rows(out / "recording.rrd")
    assert rows[paths.FORCE] == sum(episode["length"] for episode in result["per_episode"]) > 0
