"""Training configs: presets, YAML files, and bad values refused with a message that says what to change."""

import subprocess
import sys

import pytest
from pydantic import ValidationError

from workflows.training.config import build_config, load_config_file, load_presets, paper_curriculum


def test_paper_preset_is_the_papers_table():
    config = build_config("paper")
    hp = config.hyperparams
    assert hp.net_arch == [512, 512, 512] and hp.activation == "relu"
    assert hp.learning_rate == 1e-3 and hp.buffer_size == 10_000 and hp.batch_size == 2048
    assert config.device == "auto"


def test_presets_file_has_paper_and_cpu():
    assert {"paper", "cpu"} <= set(load_presets())


def test_yaml_config_file_overrides_the_preset(tmp_path):
    path = tmp_path / "run.yml"
    path.write_text(
        "preset: paper\nalgo: sac\nsteps: 1234\nhyperparams:\n  batch_size: 64\n"
        "env_kwargs:\n  vial:\n    in_rack: false\n"
    )
    config = load_config_file(path)
    assert config.algo.value == "sac" and config.steps == 1234
    assert config.hyperparams.batch_size == 64 and config.hyperparams.net_arch == [512, 512, 512]
    assert config.env_kwargs == {"vial": {"in_rack": False}}


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"hyperparams": {"batch_size": 0}}, "batch_size"),
        ({"hyperparams": {"learning_rate": -1}}, "learning_rate"),
        ({"hyperparams": {"n_quantiles": 2, "top_quantiles_to_drop_per_net": 2}}, "must be below n_quantiles"),
        ({"env_id": "PandaReach-v3"}, "unknown env_id"),
        ({"env_kwargs": {"vial": {"inner_radius": 5}}}, "inner_radius"),
        ({"algo": "ppo"}, "algo"),
        ({"device": "tpu"}, "device must be"),
        ({"steps": 0}, "steps"),
    ],
)
def test_bad_config_values_are_refused(overrides, message):
    with pytest.raises(ValidationError) as err:
        build_config("cpu", overrides)
    assert message in str(err.value)


def test_unknown_preset_names_the_choices():
    with pytest.raises(ValueError, match="use one of cpu, cpu_force_band, paper"):
        build_config("fastest")


def test_paper_curriculum_starts_at_the_top_then_outside():
    stages = paper_curriculum(10_000)
    assert [s.name for s in stages] == ["top_of_vial", "outside"]
    assert sum(s.max_steps for s in stages) == 10_000
    assert stages[0].promote_at == 0.9 and stages[1].start.low[2] > 0.06


def test_cli_refuses_a_bad_config_with_exit_code_2(tmp_path):
    path = tmp_path / "bad.yml"
    path.write_text("preset: cpu\nhyperparams:\n  batch_size: -3\n")
    done = subprocess.run(
        [sys.executable, "-m", "scrapelab.cli", "train", "--config", str(path), "--out", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 2
    assert "batch_size" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "run").exists()


def test_the_shipped_run_configs_are_valid():
    from pathlib import Path

    configs = sorted((Path(__file__).resolve().parents[2] / "workflows" / "training" / "configs").glob("*.yml"))
    assert configs
    for path in configs:
        config = load_config_file(path)
        assert config.total_steps == config.steps  # the stages spend exactly the run's budget
