"""The environments honour gymnasium's and stable-baselines3's contracts."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from pydantic import ValidationError
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from workflows import ENV_IDS

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_checker_passes(make_env, env_id):
    gym_check_env(make_env(env_id).unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_checker_passes(make_env, env_id):
    sb3_check_env(make_env(env_id).unwrapped, warn=True)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_episode_is_truncated_after_50_steps(make_env, env_id):
    env = make_env(env_id)
    env.reset(seed=0)
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(np.zeros(3, dtype=np.float32))
        steps += 1
        assert not terminated and steps <= 50
    assert steps == 50


def test_observation_layout_and_bounds(make_env):
    env = make_env()
    obs, info = env.reset(seed=3)
    tcp = env.unwrapped.robot.get_tcp_position()
    np.testing.assert_allclose(obs["observation"][:3], tcp, atol=1e-6)
    np.testing.assert_allclose(obs["achieved_goal"], tcp, atol=1e-6)
    assert env.observation_space.contains(obs)
    goal = obs["desired_goal"]
    spec = env.unwrapped.spec_
    assert spec.goal_height[0] <= goal[2] - spec.vial.floor_thickness <= spec.goal_height[1]
    assert np.hypot(goal[0], goal[1]) < spec.vial.inner_radius
    # Experiment I starts at the top of the vial, inside it.
    assert info["inside"] and obs["observation"][2] > 0.04


def test_insert_env_starts_outside_the_vial(make_env):
    env = make_env("scrapelab/PandaInsertScrape-v0")
    rim = env.unwrapped.spec_.vial.height + env.unwrapped.spec_.vial.floor_thickness
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        assert obs["observation"][2] > rim and not info["inside"]


def test_start_region_is_a_parameter(make_env):
    env = make_env(start={"low": (-0.004, 0.0, 0.03), "high": (0.004, 0.004, 0.04)})
    starts = np.array([env.reset(seed=s)[0]["observation"][:3] for s in range(6)])
    assert np.all(starts[:, 2] > 0.03 - 0.001) and np.all(starts[:, 2] < 0.04 + 0.002)
    assert np.ptp(starts[:, 0]) > 0.001  # drawn, not fixed


def test_rgb_array_rendering_is_headless(make_env):
    env = make_env(render_width=64, render_height=48)
    env.reset(seed=0)
    image = env.render()
    assert image.shape == (48, 64, 3) and image.dtype == np.uint8
    assert image.std() > 0  # an actual picture, not a blank frame


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"vial": {"inner_radius": -0.01}}, "inner_radius"),
        ({"scraper": {"length": 0.05}}, "length"),
        ({"powder": {"profile": "everywhere"}}, "profile"),
        ({"reward": {"w0": -1}}, "w0"),
        ({"vial": {"colour": "red"}}, "colour"),
        ({"start": {"low": (0, 0, 0.1), "high": (0, 0, 0.05)}}, "low.z"),
        ({"scraper": {"blade_width": 0.019}, "vial": {"inner_radius": 0.008}}, "blade does not fit"),
    ],
)
def test_bad_parameters_are_refused_with_the_field_named(kwargs, field):
    with pytest.raises(ValidationError) as err:
        gym.make("scrapelab/PandaScrape-v0", **kwargs)
    assert field in str(err.value)
