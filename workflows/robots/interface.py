"""What a scraping run needs from a robot: the :class:`ScrapingRobot` interface, and the base of
the wrappers that add one behaviour around any robot (:class:`ScrapingRobotWrapper`).

A scraping run only talks to a :class:`ScrapingRobot`. The simulated Panda implements it
(``simulated.py``); a hardware driver for the real arm (an F/T sensor on the flange, a tool holder,
a vial turntable) implements the same methods. Nothing here names a simulator.

All positions are metres in the robot's world frame, forces newtons on the tool, times seconds.
A robot raises :class:`RobotFault` when the arm stopped itself (the run asks for an operator) and
:class:`RobotUnreachable` when it no longer answers (the run fails), never a silent continue.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

# The controller's press cap by default, N: the normal force it lets a policy press with (a run's
# ``press_force_n``; None turns the cap off). One figure, read by the run's parameters and both robots.
PRESS_FORCE_N = 10.0


@dataclass
class Feedback:
    """What the robot reports after one control step."""

    observation: dict[str, np.ndarray]  # the policy's observation (TCP position, force, goal)
    tcp: np.ndarray
    tcp_orientation: np.ndarray  # quaternion (x, y, z, w)
    force: np.ndarray
    wall_contact: bool
    reached_goal: bool
    powder_removed: float
    joint_angles: np.ndarray
    vial_tilt: float


class RobotFault(RuntimeError):
    """The arm stopped itself (a reflex, a control error) or cannot do what it was told: a person must
    look at it. A run asks for attention with this message as its reason, then takes reset or abort."""


class RobotUnreachable(RuntimeError):
    """The robot no longer answers (connection lost, controller off): the run fails, saying so."""


class ScrapingRobot(Protocol):
    """What a scraping run needs from a robot (simulated or real)."""

    @property
    def control_period(self) -> float:
        """Seconds per control step."""
        ...

    def take_tool(self) -> None:
        """Pick the scraper from its holder."""
        ...

    def return_tool(self) -> None:
        """Put the scraper back in its holder."""
        ...

    def rotate_vial(self, angle: float) -> None:
        """Turn the vial about its axis (radians, counter-clockwise seen from above)."""
        ...

    def start_pass(self, seed: int, region: int, pass_index: int) -> Feedback:
        """Go to the scraping start pose and draw this pass's goal at the bottom of the vial.

        ``region`` and ``pass_index`` (both from 0) say where in the run the pass is, for a driver's
        log or a wrapper's bookkeeping; ``seed`` draws the goal.
        """
        ...

    def step(self, action: np.ndarray) -> Feedback:
        """Apply one policy action (the environment's action space) for one control step."""
        ...

    def retreat_step(self) -> Feedback:
        """One control step of the retreat towards the start pose (bounded speed)."""
        ...

    def distance_to_start(self) -> float:
        """How far the tool centre point is from the start pose, m."""
        ...

    def hold(self) -> None:
        """Hold the current joint angles; nothing moves until the next command."""
        ...

    def rehome(self) -> None:
        """Back to the home pose (after an operator freed the tool by hand)."""
        ...

    def powder_map(self) -> np.ndarray:
        """Powder left per cell (sectors x bands), as fractions of a full coat; NaN where the robot
        cannot measure it (a real cell has no sensor for it): the run then reports it unmeasured."""
        ...

    def initial_powder(self) -> np.ndarray:
        """The powder map before the run."""
        ...

    def vial_rotation(self) -> float:
        """How far the vial has turned since the run began, radians."""
        ...


class ScrapingRobotWrapper:
    """A :class:`ScrapingRobot` that passes every call to the robot it wraps (gymnasium's
    ``Wrapper``, for robots): a subclass overrides only the calls whose behaviour it changes, and
    neither the wrapped robot nor the run driving it knows it is there."""

    def __init__(self, robot: ScrapingRobot) -> None:
        self.robot = robot

    @property
    def control_period(self) -> float:
        return self.robot.control_period

    def take_tool(self) -> None:
        self.robot.take_tool()

    def return_tool(self) -> None:
        self.robot.return_tool()

    def rotate_vial(self, angle: float) -> None:
        self.robot.rotate_vial(angle)

    def start_pass(self, seed: int, region: int, pass_index: int) -> Feedback:
        return self.robot.start_pass(seed, region, pass_index)

    def step(self, action: np.ndarray) -> Feedback:
        return self.robot.step(action)

    def retreat_step(self) -> Feedback:
        return self.robot.retreat_step()

    def distance_to_start(self) -> float:
        return self.robot.distance_to_start()

    def hold(self) -> None:
        self.robot.hold()

    def rehome(self) -> None:
        self.robot.rehome()

    def powder_map(self) -> np.ndarray:
        return self.robot.powder_map()

    def initial_powder(self) -> np.ndarray:
        return self.robot.initial_powder()

    def vial_rotation(self) -> float:
        return self.robot.vial_rotation()
