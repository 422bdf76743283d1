"""scripts/episode_ends.py: where a policy's episodes start and end in the vial's frame (what
docs/results.md (b) uses to say how Experiment II's seed 1 fails)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

# scripts/episode_ends.py as a process.
pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "episode_ends.py"
SHIPPED = ROOT / "workflows" / "policies" / "tqc_panda_scrape_v0.zip"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=300)


def test_it_says_where_each_episode_started_and_ended(tmp_path):
    out = tmp_path / "ends.json"
    done = run(str(SHIPPED), "--episodes", "2", "--start", "top_of_vial", "--json", str(out))
    assert done.returncode == 0, done.stderr[-2000:]
    rows = json.loads(out.read_text())
    assert [row["seed"] for row in rows] == [50_000, 50_001]  # the fresh episodes of a run's final_eval
    for row in rows:
        assert row["start_mm"][2] == 50.0  # the top-of-vial start: 50 mm over the inner floor, 6 mm off the axis
        assert row["start_radius_mm"] == 6.0
        if row["success"]:  # within the goal's 4 mm, in the vial
            assert row["end_where"] == "inside" and row["end_to_goal_mm"] < 4.0
    assert f"{sum(row['success'] for row in rows)}/2 succeed" in done.stdout


def test_a_missing_policy_is_named():
    done = run("runs/no_such_run/policy.zip")
    assert done.returncode == 2
    assert "runs/no_such_run/policy.zip: no such policy file" in done.stderr
