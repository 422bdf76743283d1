"""PandaScrape environments: the scraping task wired to the Panda with its scraper (panda-gym style)."""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from panda_gym.envs.core import RobotTaskEnv

from workflows.envs.config import START_INSIDE_TOP, START_OUTSIDE, RewardSpec, StartRegion, TaskSpec, task_spec
from workflows.envs.panda import PandaScraper
from workflows.envs.sim import ScrapeSim
from workflows.envs.task import Scrape
from workflows.envs.world import VIAL_POSITION

# Physics at 1/500 s with 20 substeps, as panda-gym: a control step is 40 ms (25 Hz).
N_SUBSTEPS = 20


_libc = ctypes.CDLL(None)


@contextmanager
def _native_stdout_silenced() -> Iterator[None]:
    """pybullet's C code prints its connection options to stdout; keep them off our output."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # captured or replaced stdout: nothing to guard
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), fd)
            yield
            _libc.fflush(None)  # C-buffered text (pybullet's banner at import) goes to /dev/null too
    finally:
        os.dup2(saved, fd)
        os.close(saved)


class ScrapeEnv(RobotTaskEnv):
    """Goal-conditioned vial scraping.

    Observation: ``observation`` = TCP position (m) and ``tanh(F / 10 N)`` of the contact force on the
    scraper; ``achieved_goal`` = TCP position; ``desired_goal`` = a target at the bottom of the vial.
    ``info`` carries the goal-independent reward terms (``r_contact``, ``r_vial``), the contact, the
    true contact force (``force``, N), what the force sensor reported (``measured_force``, N: the
    same unless ``randomisation.force_sensor`` is on), vial displacement and tilt, and the powder
    removed and remaining.

    Keyword arguments ``vial``, ``scraper``, ``powder``, ``reward``, ``start``, ``goal_height``,
    ``region_angle`` and ``randomisation`` take the models of :mod:`workflows.envs.config` or plain
    dicts. Domain randomisation (off by default) is drawn at each reset from the env's own RNG, so
    ``reset(seed=s)`` gives the same vial, sensor bias and latency every time: the vial's by the task,
    the sensor's and the latency by the robot (from a stream of its own, so that turning the sensor
    on does not change the vials, starts and goals drawn).

    .. note:: With sensor noise, the observation carries the noisy reading while the reward's force
       term reads the true force in ``info["force"]``: the reward is a simulation-only training
       signal, so it can say what the real force was, and the policy learns to keep the *real* force
       in the band through a biased, noisy sensor. Each reading's noise is drawn once, at the step,
       and stored in the transition's ``info``; HER never redraws it.

    ``reset(options=...)`` accepts ``keep_powder`` (carry the powder map on, for multi-pass runs) and
    ``vial_rotation`` (turn the vial by this many radians before the episode).
    """

    def __init__(
        self,
        render_mode: str = "rgb_array",
        renderer: str = "Tiny",
        max_step: float = 0.0025,
        render_width: int = 480,
        render_height: int = 360,
        **spec: Any,
    ) -> None:
        self.spec_ = task_spec(**spec)
        with _native_stdout_silenced():
            sim = ScrapeSim(render_mode=render_mode, renderer=renderer, n_substeps=N_SUBSTEPS)
        sim.create_plane(z_offset=-0.4)
        sim.create_table(length=1.1, width=0.7, height=0.4, x_offset=-0.3)
        randomisation = self.spec_.randomisation
        robot = PandaScraper(
            sim,
            self.spec_.scraper,
            max_step=max_step,
            force_sensor=randomisation.force_sensor,
            action_delay=randomisation.action_delay,
            blade_stiffness=randomisation.blade_stiffness,
        )
        task = Scrape(sim, robot, self.spec_)
        self._initial_state: int | None = None
        super().__init__(
            robot,
            task,
            render_width=render_width,
            render_height=render_height,
            render_target_position=VIAL_POSITION + np.array([0.0, 0.0, 0.05]),
            render_distance=0.45,
            render_yaw=60,
            render_pitch=-35,
        )
        self.robot: PandaScraper
        self.task: Scrape
        position = spaces.Box(-2.0, 2.0, shape=(3,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            dict(
                observation=spaces.Box(
                    np.array([-2.0, -2.0, -2.0, -1.0, -1.0, -1.0], dtype=np.float32),
                    np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0], dtype=np.float32),
                    dtype=np.float32,
                ),
                desired_goal=position,
                achieved_goal=position,
            )
        )

    # The same scene every episode: restoring one saved state also resets pybullet's contact cache,
    # so an episode depends only on the seed, not on the episodes before it.
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super(RobotTaskEnv, self).reset(seed=seed, options=options)
        if seed is not None or self.task.np_random is None:
            self.task.np_random, _ = seeding.np_random(seed)
            self.robot.np_random = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        options = options or {}
        with self.sim.no_rendering():
            if self.task.rebuilds_vial:
                # The scene is saved without a vial: each episode builds one of its own.
                self.task.remove_vial()
            if self._initial_state is None:
                self._initial_state = self.sim.save_state()
            else:
                self.sim.restore_state(self._initial_state)
            if "vial_rotation" in options:
                self.task.vial_rotation = float(options["vial_rotation"])
            self.robot.reset()
            self.robot.randomise_episode()
            self.task.reset(keep_powder=bool(options.get("keep_powder", False)))
            self.robot.teleport_tcp(self.task.start_position)
            # Contact points are those of the last simulated step, which restoreState leaves as they
            # were: recompute them for this pose, or the first force reading is the previous episode's.
            self.sim.physics_client.performCollisionDetection()
            self.task.begin_episode()
            self.task.update(scrape=False)
        observation = self._get_obs()
        info = self._info(observation)
        return observation, info

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        self.robot.set_action(action)
        self.sim.step()
        self.task.update()
        observation = self._get_obs()
        info = self._info(observation)
        terminated = bool(info["is_success"])
        reward = float(self.task.compute_reward(observation["achieved_goal"], observation["desired_goal"], info))
        return observation, reward, terminated, False, info

    def _info(self, observation: dict[str, np.ndarray]) -> dict[str, Any]:
        info = self.task.step_info()
        info["force"] = self.robot.last_force.copy()
        info["measured_force"] = self.robot.last_measured_force.copy()
        info["is_success"] = bool(self.task.is_success(observation["achieved_goal"], observation["desired_goal"], info))
        return info

    def set_start_region(self, region: StartRegion | dict[str, Any]) -> None:
        """Where the next episodes start (a curriculum widens it stage by stage)."""
        start = region if isinstance(region, StartRegion) else StartRegion.model_validate(region)
        self.spec_ = self.spec_.model_copy(update={"start": start})
        self.task.spec = self.spec_

    def set_reward(self, reward: RewardSpec | dict[str, Any]) -> None:
        """The reward of the next steps (a curriculum may change it stage by stage: learn contact with
        the paper's reward, then keep the force in a band). ``compute_reward`` uses it at once, on
        relabelled transitions of the past too, so their ``info`` must hold what it reads."""
        spec = reward if isinstance(reward, RewardSpec) else RewardSpec.model_validate(reward)
        self.spec_ = self.spec_.model_copy(update={"reward": spec})
        self.task.spec = self.spec_

    # save_state / restore_state also carry the task's own state (goal, powder, vial rotation).
    def save_state(self) -> int:
        state_id = super().save_state()
        self._saved_goal[state_id] = (
            self.task.goal.copy(),
            self.task.powder.cells.copy(),
            self.task.vial_rotation,
            self.task._prev_tip.copy(),
            self.task._vial_home.copy(),
            self.robot.joint_targets.copy(),  # pybullet's saved state leaves the motors' set-points out
        )
        return state_id

    def restore_state(self, state_id: int) -> None:
        self.sim.restore_state(state_id)
        goal, cells, rotation, prev_tip, home, joint_targets = self._saved_goal[state_id]
        self.robot.control_joints(joint_targets)
        self.task.goal = goal.copy()
        self.task.powder.cells = cells.copy()
        self.task.vial_rotation = rotation
        self.task._prev_tip = prev_tip.copy()
        self.task._vial_home = home.copy()


class PandaScrapeEnv(ScrapeEnv):
    """Experiment I: a fixed start at the top of the vial, inside; scrape down to the goal."""

    def __init__(self, start: StartRegion | dict[str, Any] = START_INSIDE_TOP, **kwargs: Any) -> None:
        super().__init__(start=start, **kwargs)


class PandaInsertScrapeEnv(ScrapeEnv):
    """Experiment II: start outside the vial, so the policy must insert the scraper and then scrape."""

    def __init__(self, start: StartRegion | dict[str, Any] = START_OUTSIDE, **kwargs: Any) -> None:
        super().__init__(start=start, **kwargs)


__all__ = ["PandaInsertScrapeEnv", "PandaScrapeEnv", "ScrapeEnv", "TaskSpec"]
