"""The controller's press cap, and "off" meaning off: with ``press_force_n`` None the policy's
action reaches the arm as the policy gave it, its push towards the wall inside the vial included."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

import workflows.envs.registration  # noqa: F401  (registers the environments)
from workflows.envs.config import START_INSIDE_TOP
from workflows.robots.simulated import SimulatedScrapingRobot


def robot_recording_actions(press_force_n: float | None) -> tuple[SimulatedScrapingRobot, list[np.ndarray]]:
    env = gym.make("scrapelab/PandaScrape-v0", start=START_INSIDE_TOP.model_dump()).unwrapped
    robot = SimulatedScrapingRobot(env, press_force_n=press_force_n)  # type: ignore[arg-type]
    sent: list[np.ndarray] = []
    step = env.step

    def recording(action: Any) -> Any:
        sent.append(np.asarray(action, dtype=np.float64).copy())
        return step(action)

    env.step = recording  # type: ignore[method-assign]
    robot.take_tool()
    robot.start_pass(seed=0, region=0, pass_index=0)
    return robot, sent


def test_with_the_cap_off_the_policys_action_reaches_the_arm_untouched() -> None:
    towards_the_wall = np.array([0.0, 1.0, -0.5])  # full speed at the glass, inside the vial
    robot, sent = robot_recording_actions(press_force_n=None)
    try:
        for _ in range(12):
            robot.step(towards_the_wall)
        assert all(np.allclose(action, towards_the_wall) for action in sent), sent
    finally:
        robot.env.close()


def test_with_the_cap_on_the_push_at_the_glass_is_slowed() -> None:
    towards_the_wall = np.array([0.0, 1.0, -0.5])
    robot, sent = robot_recording_actions(press_force_n=10.0)
    try:
        for _ in range(12):
            robot.step(towards_the_wall)
        assert any(action[1] < 1.0 for action in sent)  # the cap (and its approach speed) acted
    finally:
        robot.env.close()
