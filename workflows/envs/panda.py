"""The Franka Panda holding a laboratory scraper, commanded by small Cartesian steps of the blade tip."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import pybullet
from gymnasium import spaces
from panda_gym.envs.core import PyBulletRobot

from workflows.envs.config import ForceSensorRandomisation, ScraperSpec
from workflows.envs.scraper_urdf import BLADE_LINK, HANDLE_LINK, TIP_LINK, panda_with_scraper_urdf
from workflows.envs.sim import ScrapeSim
from workflows.envs.world import FORCE_SCALE

ARM_JOINTS = np.arange(7)
FINGER_JOINTS = np.array([9, 10])
# Tool pointing straight down, blade faces normal to the world y axis (facing the +y wall of the vial).
TOOL_ORIENTATION = np.array([1.0, 0.0, 0.0, 0.0])
NEUTRAL_JOINTS = np.array([0.0, 0.41, 0.0, -1.85, 0.0, 2.26, 0.79])
_DAMPING_MATRIX = (1e-3) ** 2 * np.eye(6)  # damped least squares: well-posed near singularities
_ORIGIN = [0.0, 0.0, 0.0]
BLADE_DAMPING = 2.0  # N s/m per contact point of a flexible blade (ScraperSpec.blade_stiffness)


class PandaScraper(PyBulletRobot):
    """Panda with a scraper in its closed gripper; the tool centre point (TCP) is the blade tip.

    Action ``(dx, dy, dz)`` in ``[-1, 1]^3`` sets the TCP target at most ``max_step`` metres per
    axis from where the TCP is; inverse kinematics turns it into joint targets within the
    joint limits, keeping the tool's orientation fixed.

    The force is the sum of the contact forces that every other body exerts on the scraper (handle
    and blade), in world axes, read from pybullet's contact solver at the end of the control step.

    .. note:: Why contact forces and not a force/torque joint sensor on the flange: pybullet's joint
       sensor reports the constraint force of the fixed joint, which carries the tool's weight and the
       inertial and motor-servo transients of position control; taring those out is noisy at 25 Hz.
       The contact force is what a tared F/T sensor measures in steady state, is exactly zero in free
       space, and is the collision-detection signal the paper's simulation used.

    Domain randomisation of the robot (off by default): ``force_sensor`` adds a bias drawn per
    episode and white noise per reading to what the policy observes (:attr:`last_measured_force`,
    ``info["measured_force"]``); :attr:`last_force` stays the true contact force (``info["force"]``,
    what the reward and a run's force limit use). ``action_delay`` is a range of control latency,
    drawn per episode: each action takes effect that many steps later (the arm holds until then).
    Both draw from :attr:`np_random`, which the env seeds on ``reset(seed=...)``.
    """

    def __init__(
        self,
        sim: ScrapeSim,
        scraper: ScraperSpec,
        base_position: np.ndarray | None = None,
        max_step: float = 0.0025,
        force_sensor: ForceSensorRandomisation | None = None,
        action_delay: tuple[int, int] | None = None,
        blade_stiffness: tuple[float, float] | None = None,
    ) -> None:
        self.scraper = scraper
        self.max_step = max_step
        self.force_sensor = force_sensor or ForceSensorRandomisation()
        self.action_delay_range = action_delay
        self.blade_stiffness_range = blade_stiffness
        self.np_random = np.random.default_rng()
        self.force_bias = np.zeros(3)
        self.action_delay = 0
        self._pending_actions: deque[np.ndarray] = deque()
        action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        super().__init__(
            sim,
            body_name="panda",
            file_name=str(panda_with_scraper_urdf(scraper)),
            base_position=base_position if base_position is not None else np.array([-0.6, 0.0, 0.0]),
            action_space=action_space,
            joint_indices=np.concatenate([ARM_JOINTS, FINGER_JOINTS]),
            joint_forces=np.array([87.0, 87.0, 87.0, 87.0, 12.0, 120.0, 120.0, 170.0, 170.0]),
        )
        client = self.sim.physics_client
        self.body_id = self.sim._bodies_idx[self.body_name]
        names = {client.getJointInfo(self.body_id, j)[12].decode(): j for j in range(client.getNumJoints(self.body_id))}
        self.tip_link = names[TIP_LINK]
        self.blade_link = names[BLADE_LINK]
        self.tool_links = frozenset({names[HANDLE_LINK], self.blade_link})
        movable = [j for j in range(client.getNumJoints(self.body_id)) if client.getJointInfo(self.body_id, j)[2] != 4]
        info = [client.getJointInfo(self.body_id, j) for j in movable]
        self._lower = np.array([i[8] for i in info])
        self._upper = np.array([i[9] for i in info])
        self._fingers_closed = np.array([scraper.handle_radius] * 2)
        if scraper.blade_stiffness is not None:
            self.set_blade_stiffness(scraper.blade_stiffness)
        self.last_force = np.zeros(3)
        self.last_measured_force = self.last_force
        self.joint_targets = np.zeros(len(self.joint_indices))
        self._joint_list = self.joint_indices.tolist()
        self._zeros = [0.0] * len(self._joint_list)
        self._force_list = self.joint_forces.tolist()

    # -- commands ---------------------------------------------------------------------------
    def set_action(self, action: np.ndarray) -> None:
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        if self.action_delay:
            # Latency: the action of ``action_delay`` steps ago takes effect; until then, hold.
            self._pending_actions.append(action)
            action = self._pending_actions.popleft() if len(self._pending_actions) > self.action_delay else np.zeros(3)
        # From where the TCP is, as panda-gym does: a blade held back by the wall presses with a
        # force proportional to the commanded step (about 160 N per unit action), never winding up.
        pos, orn = self.sim.get_link_state(self.body_id, self.tip_link)[:2]
        arm = self._ik(np.asarray(pos) + action * self.max_step, pose=(pos, orn))
        self.control_joints(np.concatenate([arm, self._fingers_closed]))

    def control_joints(self, target_angles: np.ndarray) -> None:
        self.joint_targets = np.asarray(target_angles, dtype=np.float64)
        self.sim.motor_control(
            self.body_id,
            self._joint_list,
            pybullet.POSITION_CONTROL,
            targetPositions=self.joint_targets.tolist(),
            forces=self._force_list,
        )

    def hold(self) -> None:
        """Hold the current joint angles: nothing moves (used while a run waits for an operator)."""
        self.control_joints(self.get_joint_angles())

    def _ik(self, target: np.ndarray, pose: tuple[Any, Any] | None = None) -> np.ndarray:
        """Joint targets that put the TCP at ``target`` with the tool's fixed orientation.

        One damped-least-squares step on pybullet's Jacobian at the current joints: for the small
        per-step moves it is exact to a few micrometres, where ``calculateInverseKinematics`` leaves
        up to 0.5 mm on a diagonal 2.5 mm step after 20 iterations, at twice the cost.
        """
        q = [state[0] for state in self.sim.get_joint_states(self.body_id, self._joint_list)]
        pos, orn = pose if pose is not None else self.sim.get_link_state(self.body_id, self.tip_link)[:2]
        jac_t, jac_r = self.sim.calculate_jacobian(self.body_id, self.tip_link, _ORIGIN, q, self._zeros, self._zeros)
        jac = np.array(jac_t + jac_r)[:, :7]
        error = np.concatenate([np.asarray(target) - np.asarray(pos), _orientation_error(TOOL_ORIENTATION, orn)])
        step = jac.T @ np.linalg.solve(jac @ jac.T + _DAMPING_MATRIX, error)
        return np.clip(np.asarray(q[:7]) + step, self._lower[:7], self._upper[:7])

    def _ik_far(self, target: np.ndarray) -> np.ndarray:
        """pybullet's iterative IK, for large moves (placing the arm at a start pose)."""
        q = self.sim.calculate_ik(
            self.body_id,
            self.tip_link,
            targetPosition=np.asarray(target).tolist(),
            targetOrientation=TOOL_ORIENTATION.tolist(),
            maxNumIterations=100,
            residualThreshold=1e-6,
        )
        return np.clip(np.asarray(q[:7]), self._lower[:7], self._upper[:7])

    def teleport_tcp(self, target: np.ndarray, iterations: int = 8) -> float:
        """Place the arm (without simulating) so that the TCP is at ``target``; returns the error, m."""
        self.set_joint_angles(np.concatenate([NEUTRAL_JOINTS, self._fingers_closed]))
        for i in range(iterations):
            # Coarse moves with pybullet's IK, then Jacobian steps to polish the last millimetre.
            arm = self._ik_far(target) if i < iterations // 2 else self._ik(np.asarray(target))
            self.set_joint_angles(np.concatenate([arm, self._fingers_closed]))
        self.control_joints(np.concatenate([arm, self._fingers_closed]))
        return float(np.linalg.norm(self.get_tcp_position() - target))

    # -- readings ---------------------------------------------------------------------------
    def get_tcp_position(self) -> np.ndarray:
        return np.asarray(self.sim.get_link_state(self.body_id, self.tip_link)[0])

    def get_tcp_orientation(self) -> np.ndarray:
        return np.asarray(self.sim.get_link_state(self.body_id, self.tip_link)[1])

    def get_joint_angles(self) -> np.ndarray:
        states = self.sim.get_joint_states(self.body_id, self.joint_indices)
        return np.array([s[0] for s in states])

    def measure_force(self) -> np.ndarray:
        """Contact force on the scraper from everything else, N, world axes."""
        force = np.zeros(3)
        for cp in self.sim.get_contact_points(bodyA=self.body_id):
            if cp[1] == self.body_id and cp[3] in self.tool_links and cp[2] != self.body_id:
                # contactNormalOnB points from B to A, so this is the normal force B exerts on A;
                # pybullet reports the friction acting on B, hence the minus sign.
                force += cp[9] * np.asarray(cp[7])
                force -= cp[10] * np.asarray(cp[11]) + cp[12] * np.asarray(cp[13])
        self.last_force = force
        self.last_measured_force = self._sensor_reading(force)
        return force

    def _sensor_reading(self, force: np.ndarray) -> np.ndarray:
        """What the force sensor reports for the true ``force``: with its bias and noise, when on."""
        sensor = self.force_sensor
        if sensor.noise_std == 0.0 and sensor.bias == 0.0:
            return force
        reading = force + self.force_bias
        if sensor.noise_std > 0.0:
            reading = reading + self.np_random.normal(0.0, sensor.noise_std, size=3)
        return reading

    def get_obs(self) -> np.ndarray:
        self.measure_force()
        return np.concatenate([self.get_tcp_position(), np.tanh(self.last_measured_force / FORCE_SCALE)])

    def reset(self) -> None:
        self.set_joint_angles(np.concatenate([NEUTRAL_JOINTS, self._fingers_closed]))
        self.last_force = np.zeros(3)
        self.last_measured_force = self.last_force
        self._pending_actions.clear()

    def set_blade_stiffness(self, stiffness: float) -> None:
        """A flexible blade, as a soft contact: the force then grows with how far the arm pushes on
        (about 5 N/mm at 700 N/m) instead of jumping to the ~64 N/mm of a rigid blade on glass."""
        for link in sorted(self.tool_links):
            self.sim.physics_client.changeDynamics(
                self.body_id, link, contactStiffness=stiffness, contactDamping=BLADE_DAMPING
            )

    def randomise_episode(self) -> None:
        """Draw this episode's sensor bias, control latency and blade stiffness (nothing is drawn for
        what is off)."""
        if self.blade_stiffness_range is not None:
            self.set_blade_stiffness(float(self.np_random.uniform(*self.blade_stiffness_range)))
        if self.force_sensor.bias > 0.0:
            self.force_bias = self.np_random.uniform(-self.force_sensor.bias, self.force_sensor.bias, size=3)
        if self.action_delay_range is not None:
            low, high = self.action_delay_range
            self.action_delay = int(self.np_random.integers(low, high + 1))


def _orientation_error(desired: np.ndarray, current: tuple[float, ...] | np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, world frame) that turns ``current`` into ``desired`` (x, y, z, w)."""
    diff = pybullet.getDifferenceQuaternion(list(current), desired.tolist())
    axis, angle = pybullet.getAxisAngleFromQuaternion(diff)
    if angle > np.pi:
        angle -= 2 * np.pi
    return np.asarray(axis) * angle
