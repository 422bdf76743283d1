"""The PandaScrape simulation behind the :class:`~workflows.robots.interface.ScrapingRobot` interface."""

from __future__ import annotations

from typing import Any

import numpy as np

from workflows.envs.env import ScrapeEnv
from workflows.envs.world import NEWTONS_PER_ACTION, wall_reach_y
from workflows.robots.interface import PRESS_FORCE_N, Feedback

_PRESS_MEMORY_STEPS = 5
_CLEARANCE_MARGIN = 0.001  # m: slow down this far before the modelled wall (polygon, rotation, tolerances)


class SimulatedScrapingRobot:
    """The PandaScrape simulation behind the ScrapingRobot interface.

    Taking and returning the tool, and rotating the vial, are instantaneous in simulation (a real
    driver would move the arm and the turntable); going to the start pose places the arm there.
    Its simulated fault (used by :class:`~workflows.robots.faults.StuckScraperFaults`, not by a run):
    :meth:`jam_tool` fixes the blade to the vial with a constraint no retreat can overcome, as when
    the scraper wedges in the vial; :meth:`free_tool` is the operator freeing it.
    """

    def __init__(
        self, env: ScrapeEnv, press_force_n: float | None = PRESS_FORCE_N, inside_lateral_speed: float = 0.2
    ) -> None:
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
    def start_pass(self, seed: int, region: int, pass_index: int) -> Feedback:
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

        With the cap off (``press_force_n`` None) the policy's action goes to the arm as it is (within
        the action space): "off" means off, the approach speed inside the vial included.
        """
        if self.press_force_n is None:
            return np.clip(action, -1.0, 1.0).astype(np.float32)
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
