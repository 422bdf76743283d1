"""Environments as the agents see them: the PandaScrape env with its positions in centimetres.

The task's tolerances are millimetres while positions are a few centimetres: in metres the
differences a policy must resolve are ~1e-3 of its inputs. :class:`GoalScaling` expresses TCP and
goal positions in centimetres from the vial's floor centre (forces are already in [-1, 1]), and its
``compute_reward`` maps relabelled goals back to metres, so HER's rewards are the env's own.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import workflows.envs.registration  # noqa: F401  (registers the environments)
from workflows.envs.config import RewardSpec, StartRegion
from workflows.envs.world import floor_centre

POSITION_SCALE = 100.0  # observation units per metre: centimetres


def agent_origin(env: gym.Env) -> np.ndarray:
    """The vial's floor centre, in metres: where agent positions are measured from."""
    return floor_centre(env.unwrapped.spec_.vial).astype(np.float32)  # type: ignore[attr-defined]


def to_agent_observation(observation: dict[str, np.ndarray], origin: np.ndarray) -> dict[str, np.ndarray]:
    """An env observation (metres) as the agent sees it (centimetres from ``origin``)."""
    obs = observation["observation"].copy()
    obs[:3] = (obs[:3] - origin) * POSITION_SCALE
    return {
        "observation": obs.astype(np.float32),
        "achieved_goal": ((observation["achieved_goal"] - origin) * POSITION_SCALE).astype(np.float32),
        "desired_goal": ((observation["desired_goal"] - origin) * POSITION_SCALE).astype(np.float32),
    }


class GoalScaling(gym.ObservationWrapper):
    """Positions (TCP, achieved and desired goal) in centimetres from the vial's floor centre."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.origin = agent_origin(env)
        bound = np.float32(2.0 * POSITION_SCALE)
        goal = spaces.Box(-bound, bound, shape=(3,), dtype=np.float32)
        low = np.array([-bound] * 3 + [-1.0] * 3, dtype=np.float32)
        self.observation_space = spaces.Dict(
            dict(observation=spaces.Box(low, -low, dtype=np.float32), achieved_goal=goal, desired_goal=goal)
        )

    def to_metres(self, position: np.ndarray) -> np.ndarray:
        return np.asarray(position, dtype=np.float64) / POSITION_SCALE + self.origin

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return to_agent_observation(observation, self.origin)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        unwrapped = self.env.unwrapped
        return unwrapped.compute_reward(self.to_metres(achieved_goal), self.to_metres(desired_goal), info)  # type: ignore[attr-defined]

    def set_start_region(self, region: StartRegion) -> None:
        self.env.unwrapped.set_start_region(region)  # type: ignore[attr-defined]

    def set_reward(self, reward: RewardSpec) -> None:
        self.env.unwrapped.set_reward(reward)  # type: ignore[attr-defined]


class RewardTermsOnly(gym.Wrapper):
    """Keeps only the reward terms in ``info``: HER deep-copies the info of every sampled
    transition (``copy_info_dict=True``), and the full info (force arrays, powder, ...) made that copy
    the largest cost of a gradient step. The terms are those the task's reward reads
    (``task.reward_info_keys``: the force too for the ``force_band`` variant) and ``is_success``."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        task = env.unwrapped.task  # type: ignore[attr-defined]
        # The force always: a curriculum stage may switch to the force-band reward, which reads it
        # on the transitions stored before the switch too.
        self.keys = tuple(dict.fromkeys((*task.reward_info_keys, "force", "is_success")))

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {key: info[key] for key in self.keys}


def make_env(
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    start: StartRegion | None = None,
    for_training: bool = False,
) -> GoalScaling:
    """The agent's view of an env; ``for_training`` also trims ``info`` to the reward terms."""
    kwargs = dict(env_kwargs or {})
    if start is not None:
        kwargs["start"] = start.model_dump()
    env = gym.make(env_id, **kwargs)
    return GoalScaling(RewardTermsOnly(env) if for_training else env)
