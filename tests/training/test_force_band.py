"""Training with the force-band reward and domain randomisation: the preset, the config file, what
HER's stored infos keep, and a short real run."""

from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from workflows.envs.config import ForceBandSpec
from workflows.envs.task import force_band_term
from workflows.training.config import TrainConfig, build_config, load_config_file
from workflows.training.envs import make_env
from workflows.training.trainer import train

# Trains models with SB3.
pytestmark = pytest.mark.training

CONFIGS = Path(__file__).parents[2] / "workflows" / "training" / "configs"


def test_the_force_band_preset_selects_the_variant_and_keeps_a_runs_own_env_kwargs():
    assert build_config("cpu").env_kwargs == {}  # the default preset keeps the paper's reward
    config = build_config("cpu_force_band", {"env_kwargs": {"reward": {"w0": 2.0}, "vial": {"inner_radius": 0.011}}})
    assert config.env_kwargs == {"reward": {"variant": "force_band", "w0": 2.0}, "vial": {"inner_radius": 0.011}}
    assert config.hyperparams == build_config("cpu").hyperparams


def test_the_randomised_config_file_loads_and_builds_its_env():
    config = load_config_file(CONFIGS / "force_band_randomised.yml")
    assert config.env_kwargs["reward"] == {"variant": "force_band"}
    assert config.env_kwargs["randomisation"]["vial"]["inner_radius"] == [0.010, 0.015]
    env = make_env(config.env_id, config.env_kwargs, start=config.stages()[0].start, for_training=True)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(3, dtype=np.float32))
    assert set(info) == {"r_contact", "r_vial", "force", "is_success"}  # what HER stores and reads
    env.close()


def test_bad_randomisation_in_env_kwargs_is_refused_naming_the_field():
    with pytest.raises(ValidationError, match=r"randomisation\.vial\.height: low"):
        TrainConfig(env_kwargs={"randomisation": {"vial": {"height": [0.06, 0.05]}}})
    with pytest.raises(ValidationError, match="finite"):
        TrainConfig(env_kwargs={"randomisation": {"force_sensor": {"noise_std": float("nan")}}})


def test_the_agents_view_relabels_with_the_force_term():
    env = make_env("scrapelab/PandaScrape-v0", {"reward": {"variant": "force_band"}}, for_training=True)
    env.reset(seed=0)
    stored = []
    for i in range(10):
        next_obs, reward, _, _, info = env.step(np.array([0.0, 1.0 if i < 3 else 0.05, -0.4], dtype=np.float32))
        stored.append((next_obs["achieved_goal"], next_obs["desired_goal"], dict(info), reward))
    achieved, desired, infos, rewards = (np.array(column) for column in zip(*stored, strict=True))
    np.testing.assert_allclose(env.compute_reward(achieved, desired, infos), rewards, atol=1e-4)
    forces = np.stack([i["force"] for i in infos])
    assert force_band_term(forces, ForceBandSpec()).min() <= -5.0  # the impact on the wall is in there
    env.close()


def test_a_short_run_trains_with_the_force_band_and_randomisation(tmp_path):
    randomisation = {"vial": {"inner_radius": [0.011, 0.014], "free_probability": 0.3}, "action_delay": [0, 1]}
    tiny = {
        "steps": 300,
        "hyperparams": {"learning_starts": 100, "batch_size": 32, "net_arch": [32, 32], "buffer_size": 5000},
        "eval": {"every": 150, "episodes": 2},
        "checkpoint_every": 100,
        "device": "cpu",
    }
    env_kwargs = {"randomisation": randomisation, "reward": {"force_band": {"max_n": 8.0}}}
    config = build_config("cpu_force_band", {**tiny, "env_kwargs": env_kwargs})
    assert config.env_kwargs["reward"] == {"variant": "force_band", "force_band": {"max_n": 8.0}}
    result = train(config, tmp_path)
    assert result["end"] == "completed" and result["steps"] == 300
    assert (tmp_path / "policy.zip").exists()
