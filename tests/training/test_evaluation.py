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


def test_an_evaluation_runs_in_its_policys_world_under_what_it_sets():
    """``env_kwargs`` are deep-merged over the policy's own: a scraper given without its blade keeps
    the policy's flexible blade (a shallow merge dropped it and evaluated the policy rigid)."""
    sized = run_evaluation(EvaluateParams(policy="force_v1", episodes=1, env_kwargs={"scraper": {"length": 0.17}}))
    assert sized["env_kwargs"]["scraper"] == {"blade_stiffness": 700.0, "length": 0.17}
    assert sized["env_kwargs"]["reward"] == {"variant": "force_band"} and sized["world_differences"] == []
    rigid = run_evaluation(
        EvaluateParams(policy="force_v1", episodes=1, env_kwargs={"scraper": {"blade_stiffness": 300}})
    )
    assert rigid["world_differences"] == ["scraper.blade_stiffness 300 (the policy learnt with 700)"]


def test_an_episode_over_a_force_limit_is_not_a_success():
    """The same episodes judged against limits that every contact exceeds: each reached the goal (the
    paper's criterion), none is a success, and the share over each limit says why."""
    policy = EvaluateParams(policy="paper_v0", episodes=2, seed=7)
    lenient = run_evaluation(policy.model_copy(update={"force_limit_n": 200.0, "total_force_limit_n": 500.0}))
    strict = run_evaluation(policy.model_copy(update={"force_limit_n": 0.01, "total_force_limit_n": 0.01}))
    assert lenient["goal_rate"] == strict["goal_rate"] == 1.0  # the same episodes reached the goal
    assert lenient["success_rate"] == 1.0 and lenient["over_limit"] == lenient["over_fz_limit"] == 0.0
    assert strict["success_rate"] == 0.0 and strict["over_limit"] == strict["over_fz_limit"] == 1.0
    assert all(e["reached_goal"] and not e["within_limits"] and not e["success"] for e in strict["per_episode"])
    assert strict["force_limit_n"] == 0.01 and strict["total_force_limit_n"] == 0.01
