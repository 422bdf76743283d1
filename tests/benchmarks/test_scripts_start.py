"""Every benchmark script still starts (its imports and arguments work after a refactor); what it
measures is recorded in docs/benchmarks.md, never asserted here."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = sorted((Path(__file__).resolve().parents[2] / "benchmarks").glob("*.py"))


@pytest.mark.parametrize("script", BENCHMARKS, ids=[path.name for path in BENCHMARKS])
def test_the_benchmark_script_starts(script: Path) -> None:
    done = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "usage:" in done.stdout


def test_the_sim_to_sim_benchmark_ends_with_the_reason_when_a_run_needs_attention() -> None:
    """A run that asks for a person has nobody to answer it in a benchmark: it used to wait forever,
    printing nothing (975 s when the rig faulted). Now it is aborted, its figures are printed, and the
    script exits 1 saying why."""
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "sim_to_sim.py"
    command = [sys.executable, str(script), "--policy", "scripted", "--regions", "24", "--passes", "1"]
    command += ["--only-regions", "0", "--stuck", "0:0", "--skip-rig"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, (done.stdout[-2000:], done.stderr[-2000:])
    assert "sim_to_sim: the pybullet run needed attention and was aborted: " in done.stderr
    assert "stuck" in done.stderr.rsplit("sim_to_sim:", 1)[-1]
    report = json.loads(done.stdout)
    assert report["pybullet"]["state"] == "aborted" and "stuck" in report["pybullet"]["needed_attention"]
