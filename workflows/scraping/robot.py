"""The robot a scraping run drives: the ``ScrapingRobot`` interface and its simulated implementation.

A scraping run only talks to a :class:`ScrapingRobot`. A hardware driver for the real Panda (an F/T
sensor on the flange, a tool holder, a vial turntable) implements the same methods; the simulation
stays on the far side of this interface.

All positions are metres in the robot's world frame, forces newtons on the tool, times seconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from workflows.envs.env import ScrapeEnv
from workflows.envs.robot import NEWTONS_PER_ACTION
from workflows.envs.task import wall_reach_y

_PRESS_MEMORY_STEPS = 5
_CLEARANCE_MARGIN = 0.001  # m: slow down this far before the modelled wall (polygon, rotation, tolerances)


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


class ScrapingRobot(Protocol):
    """What a scraping run needs from a robot (simulated or real)."""

    control_period: float  # seconds per control step

    def take_tool(self) -> None:
        """Pick the scraper from its holder."""

    def return_tool(self) -> None:
        """Put the scraper back in its holder."""

    def rotate_vial(self, angle: float) -> None:
        """Turn the vial about its axis (radians, counter-clockwise seen from above)."""

    def start_pass(self, seed: int) -> Feedback:
        """Go to the scraping start pose and draw this pass's goal at the bottom of the vial."""

    def step(self, action: np.ndarray) -> Feedback:
        """Apply one policy action (the environment's action space) for one control step."""

    def retreat_step(self) -> Feedback:
        """One control step of the retreat towards the start pose (bounded speed)."""

    def distance_to_start(self) -> float:
        """How far the tool centre point is from the start pose, m."""

    def hold(self) -> None:
        """Hold the current joint angles; nothing moves until the next command."""

    def rehome(self) -> None:
        """Back to the home pose (after an operator freed the tool by hand)."""

    def powder_map(self) -> np.ndarray:
        """Powder left per cell (sectors x bands), as fractions of a full coat."""

    def initial_powder(self) -> np.ndarray: ...

    def vial_rotation(self) -> float: ...


class SimulatedScrapingRobot:
    """The PandaScrape simulation behind the ScrapingRobot interface.

    Taking and returning the tool, and rotating the vial, are instantaneous in simulation (a real
    driver would move the arm and the turntable); going to the start pose places the arm there.
    Faults: :meth:`jam_tool` fixes the blade to the vial with a constraint no retreat can overcome,
    as when the scraper wedges in the vial; :meth:`free_tool` is the operator freeing it.
    """

    def __init__(self, env: ScrapeEnv, press_force_n: float | None = 10.0, inside_lateral_speed: float = 0.2) -> None:
        self.env = env
        self.press_force_n = press_force_n
        self.inside_lateral_speed = inside_lateral_speed
        self._press_direction = np.zeros(3)
        self._press_memory = 0
        self.control_period = env.sim.dt
        self._jam: int | None = None
        self._start = np.zeros(3)
        self.tool_in_hand = False

    # -- tool and vial ------------------------------------------------------------------------
    def take_tool(self) -> None:
        self.tool_in_hand = True

    def return_tool(self) -> None:
        self.tool_in_hand = False

    def rotate_vial(self, angle: float) -> None:
        self.env.task.rotate_vial(angle)

    def vial_rotation(self) -> float:
        return self.env.task.vial_rotation

    # -- motion ----------------------------------------------------------------------------------
    def start_pass(self, seed: int) -> Feedback:
        if not self.tool_in_hand:
            raise RuntimeError("start_pass without the scraper in hand: call take_tool first")
        obs, info = self.env.reset(seed=seed, options={"keep_powder": True})
        self._press_memory = 0
        self._start = self.env.task.start_position.copy()
        return self._feedback(obs, info)

    def step(self, action: np.ndarray) -> Feedback:
        obs, _, _, _, info = self.env.step(self._limit_press(np.asarray(action, dtype=np.float64)))
        return self._feedback(obs, info)

    def _limit_press(self, action: np.ndarray) -> np.ndarray:
        """The controller's force limit: the part of an action that presses into what the tool
        touches is capped so that the contact force stays near ``press_force_n``.

        A learned policy, rewarded for contact but not for gentleness, presses as hard as the arm
        can (about 100 N); the paper's controller closes the loop on the F/T sensor below the
        policy. Against glass the position-servoed arm gives about ``NEWTONS_PER_ACTION`` newtons
        per unit of action into the wall, so the cap is an action, not a force.
        """
        if self.env.task.last_report.inside:
            # Towards the wall no faster than the clearance left (the vial's geometry is known), and
            # at most slowly once there: the impact of a full-speed step into glass is ~100 N.
            action = action.copy()
            clearance = self._wall_clearance()
            action[1] = min(action[1], max(clearance / self.env.robot.max_step, self.inside_lateral_speed))
        # The wall's normal is horizontal; the vertical part of the force is friction from sliding,
        # which must not be mistaken for pressing (it would stop the scraping stroke itself).
        force = self.env.robot.last_force * np.array([1.0, 1.0, 0.0])
        magnitude = float(np.linalg.norm(force))
        if self.press_force_n is None:
            return np.clip(action, -1.0, 1.0).astype(np.float32)
        if magnitude > 1e-6:
            self._press_direction = -force / magnitude  # the direction the tool presses in
            self._press_memory = _PRESS_MEMORY_STEPS
        elif self._press_memory > 0:
            # Contact lost a moment ago (often because the cap itself eased off): the wall is still
            # there, so keep capping along its normal instead of letting a full-speed step hit it.
            self._press_memory -= 1
        else:
            return np.clip(action, -1.0, 1.0).astype(np.float32)
        into = self._press_direction
        pressing = float(action @ into)
        allowed = self.press_force_n / NEWTONS_PER_ACTION * (self.press_force_n / max(magnitude, self.press_force_n))
        if pressing > allowed:
            action = action - (pressing - allowed) * into
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def retreat_step(self) -> Feedback:
        robot = self.env.robot
        tcp = robot.get_tcp_position()
        delta = self._start - tcp
        # Up first when low in the vial (never drag the blade sideways through the glass), then over.
        if tcp[2] < self._start[2] - 0.002:
            delta[:2] = 0.0
        action = np.clip(delta / robot.max_step, -1.0, 1.0)
        return self.step(action)

    def _wall_clearance(self) -> float:
        """Distance, m, the blade can still move towards the wall in front of it (+y) before touching."""
        tcp = self.env.robot.get_tcp_position() - self.env.task.vial_floor_centre()
        return max(wall_reach_y(self.env.spec_, float(tcp[0])) - float(tcp[1]) - _CLEARANCE_MARGIN, 0.0)

    def distance_to_start(self) -> float:
        return float(np.linalg.norm(self.env.robot.get_tcp_position() - self._start))

    def hold(self) -> None:
        self.env.robot.hold()

    def rehome(self) -> None:
        robot = self.env.robot
        robot.reset()
        robot.teleport_tcp(self._start)

    # -- readings --------------------------------------------------------------------------------
    def powder_map(self) -> np.ndarray:
        return self.env.task.powder.cells.copy()

    def initial_powder(self) -> np.ndarray:
        return self.env.task.powder.initial.copy()

    def _feedback(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> Feedback:
        return Feedback(
            observation=obs,
            tcp=self.env.robot.get_tcp_position(),
            tcp_orientation=self.env.robot.get_tcp_orientation(),
            force=np.asarray(info["force"], dtype=float),
            wall_contact=bool(info["wall_contact"]),
            reached_goal=bool(info["is_success"]),
            powder_removed=float(info["powder_removed"]),
            joint_angles=self.env.robot.get_joint_angles()[:7],
            vial_tilt=float(info["vial_tilt"]),
        )

    # -- simulated faults ------------------------------------------------------------------------
    def jam_tool(self) -> None:
        """Wedge the blade in the vial: a fixed constraint far stronger than the arm."""
        if self._jam is not None:
            return
        client = self.env.sim.physics_client
        robot, task = self.env.robot, self.env.task
        # Constraint frames are relative to the centres of mass: the blade's COM, in the vial's COM frame.
        blade_pos, blade_orn = client.getLinkState(robot.body_id, robot.blade_link)[0:2]
        vial_pos, vial_orn = client.getBasePositionAndOrientation(task.vial_id)
        inv_pos, inv_orn = client.invertTransform(vial_pos, vial_orn)
        local_pos, local_orn = client.multiplyTransforms(inv_pos, inv_orn, blade_pos, blade_orn)
        self._jam = client.createConstraint(
            robot.body_id,
            robot.blade_link,
            task.vial_id,
            -1,
            client.JOINT_FIXED,
            [0, 0, 0],
            [0, 0, 0],
            local_pos,
            childFrameOrientation=local_orn,
        )
        client.changeConstraint(self._jam, maxForce=5_000)

    def free_tool(self) -> None:
        if self._jam is not None:
            self.env.sim.physics_client.removeConstraint(self._jam)
            self._jam = None
