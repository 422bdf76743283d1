"""An experiment: several seeds as parallel processes, aggregated into a curve, a plot and a table."""

import json

import pytest
from PIL import Image

from workflows.training.experiment import aggregate, run_experiment

# Trains models with SB3.
pytestmark = pytest.mark.training


def test_two_seeds_in_parallel_are_aggregated(tmp_path, tiny_config):
    summary = run_experiment(tiny_config(steps=200, eval={"every": 100, "episodes": 1}), [0, 1], tmp_path, workers=2)
    assert summary["exit_codes"] == {"0": 0, "1": 0}
    assert summary["seeds"] == 2
    assert [point["steps"] for point in summary["curve"]] == [100, 200]
    assert all(point["n"] == 2 and point["stderr"] >= 0.0 for point in summary["curve"])
    assert [row["seed"] for row in summary["table"]] == ["seed_0", "seed_1"]
    for seed in (0, 1):
        assert (tmp_path / f"seed_{seed}" / "policy.zip").is_file()
        assert json.loads((tmp_path / f"seed_{seed}" / "result.json").read_text())["end"] == "completed"
        assert (tmp_path / f"seed_{seed}" / "recording.rrd").is_file()  # each seed's CLI records its evaluations
    with Image.open(tmp_path / "curve.png") as image:
        assert image.size[0] > 300 and image.size[1] > 200
    table = (tmp_path / "summary.md").read_text()
    assert "| seed_0 |" in table and "mean ± standard error" in table
    assert json.loads((tmp_path / "aggregate.json").read_text())["seeds"] == 2


def test_aggregate_statistics(tmp_path):
    for name, rates in (("seed_0", [0.0, 0.5, 1.0]), ("seed_1", [0.0, 1.0, 1.0])):
        run = tmp_path / name
        run.mkdir()
        lines = [
            json.dumps({"type": "eval", "steps": 100 * (i + 1), "wall_s": 10.0 * (i + 1), "success_rate": r})
            for i, r in enumerate(rates)
        ]
        (run / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    summary = aggregate([tmp_path / "seed_0", tmp_path / "seed_1"], tmp_path, title="t")
    assert [round(p["mean"], 3) for p in summary["curve"]] == [0.0, 0.75, 1.0]
    assert round(summary["curve"][1]["stderr"], 3) == 0.25
    assert [(row["steps_to_90"], row["wall_s_to_90"]) for row in summary["table"]] == [(300, 30.0), (200, 20.0)]


def test_compare_plots_several_experiments(tmp_path):
    for experiment, rate in (("a", 0.5), ("b", 1.0)):
        run = tmp_path / experiment / "seed_0"
        run.mkdir(parents=True)
        (run / "metrics.jsonl").write_text(
            json.dumps({"type": "eval", "steps": 100, "wall_s": 1.0, "success_rate": rate}) + "\n"
        )
        summary = aggregate([run], tmp_path / experiment, title=experiment)
        (tmp_path / experiment / "aggregate.json").write_text(json.dumps(summary))
    from workflows.training.experiment import compare

    compare([tmp_path / "a", tmp_path / "b"], tmp_path / "both.png", labels=["A", "B"])
    with Image.open(tmp_path / "both.png") as image:
        assert image.size[0] > 300


def test_steps_to_90_counts_the_final_curriculum_stage_only(tmp_path):
    run = tmp_path / "seed_0"
    run.mkdir()
    records = [("top", 100, 1.0), ("outside", 200, 0.2), ("outside", 300, 0.95)]
    (run / "metrics.jsonl").write_text(
        "".join(
            json.dumps({"type": "eval", "steps": st, "wall_s": st / 10, "stage": stage, "success_rate": rate}) + "\n"
            for stage, st, rate in records
        )
    )
    summary = aggregate([run], tmp_path)
    assert summary["table"][0]["steps_to_90"] == 300 and summary["table"][0]["final_success"] == 0.95


def test_the_table_says_how_each_seed_s_kept_policy_did_on_fresh_episodes(tmp_path):
    for name, last, kept in (("seed_0", 0.5, 0.95), ("seed_1", 1.0, 0.7)):
        run = tmp_path / name
        run.mkdir()
        lines = [
            {"type": "eval", "steps": 100, "wall_s": 1.0, "success_rate": 1.0},
            {"type": "eval", "steps": 200, "wall_s": 2.0, "success_rate": last},
            {"type": "final_eval", "steps": 200, "wall_s": 3.0, "success_rate": kept, "episodes": 100},
        ]
        (run / "metrics.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    summary = aggregate([tmp_path / "seed_0", tmp_path / "seed_1"], tmp_path)
    assert [(r["final_success"], r["kept_success"], r["kept_episodes"]) for r in summary["table"]] == [
        (0.5, 0.95, 100),
        (1.0, 0.7, 100),
    ]
    assert [p["mean"] for p in summary["curve"]] == [1.0, 0.75]  # the curve is the periodic evaluations'
    text = (tmp_path / "summary.md").read_text()
    assert "1/2 seeds at 90 % or more" in text
    assert "| kept policy on fresh episodes |" in text and "| 0.95 (100 episodes) |" in text
    assert "| --- | --- | --- | --- | --- | --- | --- |\n" in text  # seven columns
