"""The evaluation of a policy, with what watches it given at the edge: training imports no telemetry,
and an evaluation run gives the same result whether or not it is recorded."""

import json
import subprocess
import sys

from workflows.jobs import record_evaluation
from workflows.training.evaluation import EvaluateParams, run_evaluation

FRESH_IMPORT = """
import json, sys
import workflows.training.trainer, workflows.training.evaluation, workflows.training.experiment
print(json.dumps(sorted(m for m in sys.modules if m.startswith(("workflows.telemetry", "rerun", "viser")))))
"""


def test_importing_the_trainer_loads_no_telemetry():
    done = subprocess.run([sys.executable, "-c", FRESH_IMPORT], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.strip().splitlines()[-1]) == []


def test_an_evaluation_is_recorded_only_when_the_edge_gives_its_telemetry(tmp_path):
    params = EvaluateParams(episodes=1, seed=7)
    recorded, plain = tmp_path / "recorded", tmp_path / "plain"
    with_telemetry = run_evaluation(params, run_dir=recorded, observe=record_evaluation(recorded))
    without = run_evaluation(params, run_dir=plain)
    recording = recorded / "recording.rrd"
    assert recording.is_file() and recording.stat().st_size > 10_000  # the arm's model and the episode's frames
    assert sorted(p.name for p in plain.iterdir()) == ["result.json"]  # no recording without telemetry
    assert with_telemetry == without
    assert json.loads((recorded / "result.json").read_text()) == json.loads((plain / "result.json").read_text())
    assert without["episodes"] == 1 and len(without["per_episode"]) == 1
