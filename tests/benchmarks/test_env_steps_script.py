"""The environment benchmark keeps running (no timing is asserted: rates go to docs/benchmarks.md)."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "env_steps.py"


def test_env_benchmark_reports_all_three_rates_and_ratios():
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--rounds", "1", "--steps", "60"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout[done.stdout.index("{") :])
    for key in ("scrape_steps_per_s", "raw_steps_per_s", "reach_steps_per_s", "scrape_over_raw", "scrape_over_reach"):
        assert report[key] > 0
    assert report["steps_per_round"] >= 60
