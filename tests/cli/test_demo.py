"""The README's main command: a scripted scraping episode that prints its result."""

import json

from tests.cli.conftest import run_cli


def test_demo_prints_one_json_result_per_episode():
    done = run_cli("demo", "--episodes", "2", "--seed", "4")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 2  # nothing else on stdout: pybullet's banner is kept off it
    results = [json.loads(line) for line in lines]
    assert [r["seed"] for r in results] == [4, 5]
    for result in results:
        assert result["success"] is True
        assert 0.0 < result["powder_removed"] < 0.2
        assert result["contact_ratio"] > 0.5


def test_demo_refuses_a_bad_episode_count():
    done = run_cli("demo", "--episodes", "0")
    assert done.returncode == 2
    assert "--episodes must be at least 1" in done.stderr
