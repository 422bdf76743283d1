"""A scripted scraping controller: no learning, only the observation a policy gets.

It is the baseline and the fallback of scraping runs, and the proof that the task is solvable:
rise above the rim if outside, line up over the goal, insert, bring the blade onto the wall with a
light force and slide down to the goal while holding contact.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from workflows.envs.config import TaskSpec
from workflows.envs.world import FORCE_SCALE, NEWTONS_PER_ACTION, VIAL_POSITION


class ScriptedScraper:
    """Proportional controller on the TCP with a force-regulated push into the wall.

    ``predict`` has stable-baselines3's signature, so the controller drops in wherever a trained
    policy is used.
    """

    def __init__(self, spec: TaskSpec | None = None, max_step: float = 0.0025, press_force: float = 3.0) -> None:
        self.spec = spec or TaskSpec()
        self.max_step = max_step
        self.press_force = press_force
        floor_z = VIAL_POSITION[2] + self.spec.vial.floor_thickness
        self.rim_z = floor_z + self.spec.vial.height
        self.clearance = 0.008  # how far above the rim the tip travels while outside

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        obs = observation["observation"]
        batched = np.ndim(obs) == 2
        obs_b = np.atleast_2d(obs)
        goals = np.atleast_2d(observation["desired_goal"])
        actions = np.stack([self._act(o, g) for o, g in zip(obs_b, goals, strict=True)])
        return (actions if batched else actions[0]).astype(np.float32), None

    def _act(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        tcp, force_obs = obs[:3], obs[3:6]
        force = np.arctanh(np.clip(force_obs, -0.999999, 0.999999)) * FORCE_SCALE
        step = self.max_step
        centre = VIAL_POSITION[:2]
        # Line up a little off the wall, towards the vial's centre, before going in.
        entry = np.array([goal[0], centre[1] + 0.8 * (goal[1] - centre[1])])
        lateral = entry - tcp[:2]
        radius = float(np.linalg.norm(tcp[:2] - centre))
        inside = tcp[2] < self.rim_z - 0.004 and radius < self.spec.vial.inner_radius
        if not inside:
            lined_up = np.linalg.norm(lateral) < 0.0015
            if lined_up:
                dz = -1.0
            else:  # travel at the clearance height: rise if below it, sink towards it if above
                dz = (self.rim_z + self.clearance - tcp[2]) / step
                if tcp[2] > self.rim_z + self.clearance:
                    dz = max(dz, -1.0)
            return np.clip(np.array([lateral[0] / step, lateral[1] / step, dz]), -1.0, 1.0)
        # Inside: regulate the push so that the wall presses back with about press_force newtons.
        # The position-servoed arm against glass is stiff: about 160 N per unit of action.
        wall_force = abs(force[1])
        if wall_force < 0.05:
            dy = float(np.clip((goal[1] + 0.0004 - tcp[1]) / step, 0.04, 0.3))  # creep on until it touches
        else:
            dy = (self.press_force + 0.5 * (self.press_force - wall_force)) / NEWTONS_PER_ACTION
        dx = (goal[0] - tcp[0]) / step
        dz = (goal[2] - tcp[2]) / step if wall_force >= 0.05 else 0.0
        return np.clip(np.array([dx, dy, dz]), -1.0, 1.0)
