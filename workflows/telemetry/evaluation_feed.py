"""Evaluation episodes as run messages, so that the same recorder and view show them.

:class:`EvaluationFeed` is the ``observer`` of :func:`workflows.training.evaluation.evaluate`: each
step becomes a telemetry frame (with ``reward``, ``goal`` and ``episode``; the pass is the
episode, the region 0), each episode start a progress message and the powder map, each end an
``episode_end`` event. The simulation is read through ``env.unwrapped`` (a ``ScrapeEnv``), so the
agent's view of the observation (centimetres, ``workflows/training/envs.py``) does not matter.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from workflows.envs.env import ScrapeEnv
from workflows.messages import (
    EventKind,
    EventMessage,
    PowderMessage,
    ProgressMessage,
    StateMessage,
    TelemetryMessage,
)
from workflows.protocols import Sink


class EvaluationFeed:
    """Turns evaluation episodes into run messages for ``sink`` (a recorder's or view's)."""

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
        self.sink(StateMessage(state="evaluating", reason=f"episode {episode + 1}, seed {seed}"))
        self.sink(
            ProgressMessage(
                region=0,
                pass_index=episode,
                regions=1,
                passes=self.episodes or episode + 1,
                powder_recovered=1.0 - scene.task.powder.remaining_fraction(),
            )
        )
        self.sink(PowderMessage(cells=np.round(scene.task.powder.cells, 4).tolist()))

    def on_step(self, env: gym.Env, reward: float, info: dict[str, Any]) -> None:
        scene = self._scene(env)
        robot = scene.robot
        self.step += 1
        self.sink(
            TelemetryMessage(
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
                pass_index=self.episode,
            )
        )

    def on_episode_end(self, env: gym.Env, result: dict[str, Any]) -> None:
        scene = self._scene(env)
        outcome = "success" if result.get("success") else "no success"
        self.sink(
            EventMessage(
                kind=EventKind.episode_end,
                message=f"episode {self.episode + 1}: {outcome}, return {float(result.get('return', 0.0)):.2f}",
                sim_time=round(self.step * scene.sim.dt, 3),
                data={k: _plain(v) for k, v in result.items() if k != "message"},
            )
        )
        self.sink(PowderMessage(cells=np.round(scene.task.powder.cells, 4).tolist()))


def _plain(value: Any) -> Any:
    """A numpy scalar as the Python number it holds (an event's data crosses as JSON)."""
    return value.item() if isinstance(value, np.generic) else value
