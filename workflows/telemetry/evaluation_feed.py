"""Evaluation episodes as protocol messages, so that the same recorder and view show them.

:class:`EvaluationFeed` is the ``observer`` of :func:`workflows.training.evaluation.evaluate`: each
step becomes a ``telemetry`` frame (with ``reward``, ``goal`` and ``episode``; ``pass`` is the
episode, ``region`` 0), each episode start a ``progress`` message and the powder map, each end an
``episode_end`` event. The simulation is read through ``env.unwrapped`` (a ``ScrapeEnv``), so the
agent's view of the observation (centimetres, ``workflows/training/envs.py``) does not matter.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from workflows.envs.env import ScrapeEnv
from workflows.scraping.protocol import Sink, message


class EvaluationFeed:
    """Turns evaluation episodes into protocol messages for ``sink`` (a recorder's or view's)."""

    def __init__(self, sink: Sink, episodes: int | None = None) -> None:
        self.sink = sink
        self.episodes = episodes
        self.step = 0
        self.episode = 0

    @staticmethod
    def _scene(env: gym.Env) -> ScrapeEnv:
        scene = env.unwrapped
        if not isinstance(scene, ScrapeEnv):
            raise TypeError(f"EvaluationFeed needs a scrapelab environment, got {type(scene).__name__}")
        return scene

    def on_reset(self, env: gym.Env, episode: int, seed: int) -> None:
        self.episode = episode
        scene = self._scene(env)
        self.sink(message("state", state="evaluating", reason=f"episode {episode + 1}, seed {seed}"))
        self.sink(
            message(
                "progress",
                region=0,
                regions=1,
                passes=self.episodes or episode + 1,
                powder_recovered=1.0 - scene.task.powder.remaining_fraction(),
                **{"pass": episode},
            )
        )
        self.sink(message("powder", cells=np.round(scene.task.powder.cells, 4).tolist()))

    def on_step(self, env: gym.Env, reward: float, info: dict[str, Any]) -> None:
        scene = self._scene(env)
        robot = scene.robot
        self.step += 1
        self.sink(
            message(
                "telemetry",
                step=self.step,
                sim_time=round(self.step * scene.sim.dt, 3),
                joints=[round(float(q), 5) for q in robot.get_joint_angles()[:7]],
                tcp=[round(float(x), 6) for x in robot.get_tcp_position()],
                tcp_orientation=[round(float(x), 6) for x in robot.get_tcp_orientation()],
                force=[round(float(f), 3) for f in np.asarray(info.get("force", robot.last_force))],
                contact=bool(info.get("wall_contact", False)),
                reward=round(float(reward), 4),
                goal=[round(float(x), 6) for x in scene.task.goal],
                vial_rotation=float(scene.task.vial_rotation),
                episode=self.episode,
                region=0,
                **{"pass": self.episode},
            )
        )

    def on_episode_end(self, env: gym.Env, result: dict[str, Any]) -> None:
        scene = self._scene(env)
        outcome = "success" if result.get("success") else "no success"
        self.sink(
            message(
                "event",
                kind="episode_end",
                message=f"episode {self.episode + 1}: {outcome}, return {float(result.get('return', 0.0)):.2f}",
                sim_time=round(self.step * scene.sim.dt, 3),
                **{k: v for k, v in result.items() if k != "message"},
            )
        )
        self.sink(message("powder", cells=np.round(scene.task.powder.cells, 4).tolist()))
