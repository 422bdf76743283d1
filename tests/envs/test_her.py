"""The environments plug into stable-baselines3's HER as the paper's agent uses them."""

import gymnasium as gym
import numpy as np
import pytest
from sb3_contrib import TQC
from stable_baselines3 import HerReplayBuffer

# Trains models with SB3.
pytestmark = pytest.mark.training


def test_tqc_with_her_trains_and_relabels_with_the_env_reward():
    env = gym.make("scrapelab/PandaScrape-v0")
    model = TQC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future", "copy_info_dict": True},
        learning_starts=100,
        batch_size=32,
        policy_kwargs={"net_arch": [32, 32], "n_quantiles": 5},
        seed=0,
        device="auto",
    )
    model.learn(total_timesteps=200)
    buffer = model.replay_buffer
    assert isinstance(buffer, HerReplayBuffer) and buffer.size() > 0
    samples = buffer.sample(64)
    # Relabelled rewards come from the env's compute_reward on the stored infos: within its range.
    rewards = samples.rewards.cpu().numpy()
    assert rewards.shape == (64, 1)
    assert np.all(rewards <= 0.0) and np.all(rewards >= -15.0)  # a few cm away at most, plus penalties
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(action)
    env.close()
