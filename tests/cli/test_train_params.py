"""``scrapelab train``: a flag given overrides the --config file, a flag left out does not."""

import json

import yaml

from scrapelab.cli import main

TINY = {
    "preset": "paper",
    "steps": 20,
    "hyperparams": {"learning_starts": 100, "batch_size": 16, "net_arch": [16, 16], "buffer_size": 1000},
    "eval": {"every": 20, "episodes": 3},
    "device": "cpu",
    "seed": 4,
}


def test_flags_override_the_config_file_and_unset_flags_leave_it(tmp_path):
    path = tmp_path / "run.yml"
    path.write_text(yaml.safe_dump(TINY))
    out = tmp_path / "run"
    flags = ["--preset", "cpu", "--eval-episodes", "1", "--final-eval-episodes", "2"]
    assert main(["train", "--config", str(path), *flags, "--out", str(out)]) == 0
    used = yaml.safe_load((out / "config.yaml").read_text())
    assert used["preset"] == "cpu"  # the flag, over the file's paper
    assert used["eval"] == {"every": 20, "episodes": 1, "final_episodes": 2}  # flags over the file's eval
    assert json.loads((out / "result.json").read_text())["kept_policy"]["episodes"] == 2
    assert (used["steps"], used["seed"], used["hyperparams"]["net_arch"]) == (20, 4, [16, 16])
