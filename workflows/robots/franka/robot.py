"""The Franka Panda/FR3 behind the :class:`~workflows.robots.interface.ScrapingRobot` interface, over
franky (libfranka's Python bindings): the same control step as the pybullet simulation, on an arm.

One control step: the policy's action, clipped to ``[-1, 1]`` and scaled to at most ``max_step`` per
axis (the simulation's bound), moves the blade tip from where it *is* (as panda-gym does), with the
tool held vertical. The target goes through one damped-least-squares step on libfranka's Jacobian at
the measured joints (what the simulated Panda does on pybullet's), and on as a joint motion that
pre-empts the last one (asynchronous); the step ends after ``control_period_s`` of robot time.

Frames: the policy sees what the simulation shows it. The *task frame* is the simulation's world:
its origin sits at the vial's floor centre minus ``(0, 0, floor_thickness)`` (the simulated bench),
its +y axis points from the vial's axis at the wall being scraped. Positions, the goal and the force
(on the tool, ``tanh(F / 10 N)``) are expressed in it; the action is turned from it into the base
frame. With ``vial_turning: robot`` the arm turns round the vial's axis to the next region (the task
frame turns with it; the flat blade is symmetric, so the tool's yaw is taken modulo pi to stay within
the wrist's range); with ``turntable`` the vial turns and the arm stays.

The 20 N |Fz| limit acts twice: the run's software retreat (``ScrapingRun`` reads ``Feedback.force``)
and, in libfranka's 1 kHz loop, a franky :class:`~franky.Reaction` on ``Measure.FORCE_Z`` (the
external wrench, with this pass's bias removed) that replaces the step's motion by a lift of
``backstop_retreat_m`` the moment |Fz| passes ``backstop_force_n``, whatever Python is doing. Above
both, libfranka's collision thresholds (``collision_force_n``) stop the arm with a reflex: that, and
every other control error, raises :class:`~workflows.robots.interface.RobotFault` (the run asks for
an operator); a lost connection raises :class:`~workflows.robots.interface.RobotUnreachable`, and
the operator's reset (``rehome``) connects again, so that an arm that is back can finish the run.

The force source (:class:`WrenchSource`): ``external_wrench`` reads libfranka's ``O_F_ext_hat_K``
(estimated from the joint torques; its free-space bias is removed at the start of each pass);
``ft_sensor`` reads a force-torque sensor on the flange. To add a real sensor (e.g. Robotiq's
FT300-S over its Modbus-RTU/serial stream), implement :class:`WrenchSource` (``read()``: force and
torque on the tool, N and Nm, *base frame*: rotate the sensor's own frame by the flange's pose
``O_T_EE`` times the sensor's mounting rotation), taring is done here, and pass it to
:class:`FrankaScrapingRobot` (or to :func:`open_franka_robot` as ``wrench_source``).

What the arm cannot sense is reported as unmeasured: without the simulated rig's side channel the
powder map is NaN (the run's summary says "powder not measured") and the vial's tilt is NaN (never
over a limit).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Protocol

import franky
import numpy as np

from workflows.envs.config import TaskSpec
from workflows.envs.world import FORCE_SCALE, NEWTONS_PER_ACTION, floor_centre, wall_reach_y
from workflows.robots.franka.channel import RigChannel, RigChannelError
from workflows.robots.franka.config import (
    JOINT_LOWER,
    JOINT_UPPER,
    FrankaConfig,
    Realtime,
    ToolMount,
    VialTurning,
    WrenchSourceKind,
)
from workflows.robots.interface import PRESS_FORCE_N, Feedback, RobotFault, RobotUnreachable

logger = logging.getLogger(__name__)

TOOL_DOWN = np.diag([1.0, -1.0, -1.0])  # tool z down, its x along the task's x: the pybullet tool's orientation
_DAMPING = 1e-6  # damped least squares: (1 mm)^2, as the simulated Panda's
_POSTURE_GAIN = 0.05  # null-space pull towards the home joints per step, so the elbow never wanders
_CLEARANCE = 0.03  # m above the rim for moves between regions and to the holder
_PRESS_MEMORY_STEPS = 5
_CLEARANCE_MARGIN = 0.001
_HOLDER_TOLERANCE = 0.001  # m: how close to its holder pose the blade tip is brought before grasp or release
_HOLDER_TRIES = 3  # descents into the holder before the scraper is kept in hand and a person is asked
_LOWER, _UPPER = np.array(JOINT_LOWER) + 0.02, np.array(JOINT_UPPER) - 0.02


class WrenchSource(Protocol):
    """Force and torque on the tool (N, Nm), base frame, untared: what the driver reads each step."""

    def read(self) -> np.ndarray:
        """Six numbers: force (3) then torque (3)."""
        ...


class Turntable(Protocol):
    """Turns the vial about its axis (radians, counter-clockwise seen from above)."""

    def rotate(self, angle: float) -> None: ...


class ExternalWrench:
    """libfranka's estimate of the external wrench on the stiffness frame, base frame (``O_F_ext_hat_K``)."""

    def __init__(self, robot: franky.Robot) -> None:
        self.robot = robot

    def read(self) -> np.ndarray:
        return np.asarray(self.robot.state.O_F_ext_hat_K, dtype=float)


class RigForceSensor:
    """The simulated rig's flange force-torque sensor, read over its side channel."""

    def __init__(self, channel: RigChannel) -> None:
        self.channel = channel

    def read(self) -> np.ndarray:
        reply = self.channel.request("wrench")
        return np.asarray(reply["force"] + reply["torque"], dtype=float)


class RigTurntable:
    """The simulated rig's turntable."""

    def __init__(self, channel: RigChannel) -> None:
        self.channel = channel

    def rotate(self, angle: float) -> None:
        self.channel.request("rotate", angle=angle)


def _rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotation_error(desired: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Rotation vector (base frame) that turns ``current`` into ``desired``."""
    error = desired @ current.T
    angle = math.acos(max(-1.0, min(1.0, (float(np.trace(error)) - 1.0) / 2.0)))
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([error[2, 1] - error[1, 2], error[0, 2] - error[2, 0], error[1, 0] - error[0, 1]])
    return axis / (2.0 * math.sin(angle)) * angle


@contextmanager
def franky_errors(doing: str) -> Iterator[None]:
    """franky's exceptions as the interface's: a lost connection, or a fault the arm stopped on."""
    try:
        yield
    except franky.NetworkException as err:
        raise RobotUnreachable(f"robot unreachable while {doing}: {err}") from err
    except (franky.ControlException, franky.CommandException, franky.InvalidOperationException) as err:
        raise RobotFault(
            f"the arm stopped while {doing} ({err}): look at it, clear what it hit, then send reset"
        ) from err
    except RigChannelError as err:
        raise RobotUnreachable(f"rig unreachable while {doing}: {err}") from err
    except RuntimeError as err:
        if isinstance(err, (RobotFault, RobotUnreachable)) or "Net" not in str(err):
            raise
        # franky's state reads raise a bare RuntimeError("Net Exception") when the connection is gone.
        raise RobotUnreachable(f"robot unreachable while {doing}: {err}") from err


class FrankaScrapingRobot:
    """A Franka arm holding a scraper over a vial, behind the ScrapingRobot interface.

    ``rig`` is the simulated rig's side channel (franky-sim only): the powder map, the vial's tilt
    and the jam used by tests. Without it the powder and the tilt are unmeasured (NaN).
    """

    def __init__(
        self,
        config: FrankaConfig,
        spec: TaskSpec,
        robot: franky.Robot,
        gripper: franky.Gripper | None = None,
        wrench_source: WrenchSource | None = None,
        rig: RigChannel | None = None,
        turntable: Turntable | None = None,
        press_force_n: float | None = PRESS_FORCE_N,
    ) -> None:
        if config.vial_turning is VialTurning.turntable and turntable is None:
            raise ValueError("vial_turning 'turntable' needs a Turntable (none given)")
        self.config = config
        self.spec = spec
        self.robot = robot
        self.gripper = gripper
        self.rig = rig
        self.turntable = turntable
        self.press_force_n = press_force_n
        self.wrench_source: WrenchSource = wrench_source or ExternalWrench(robot)
        self.control_period = config.control_period_s
        self.max_step = config.max_step
        self.powder_measured = rig is not None
        self.observation_origin = floor_centre(spec.vial).astype(np.float32)  # the policy's origin, task frame
        self.goal: np.ndarray | None = None
        self.tool_in_hand = config.tool_mount is ToolMount.flange
        self._backstop_fired: list[float] = []  # appended to by franky's control thread, robot time
        self._rotation = 0.0
        self._bias = np.zeros(6)
        self._start = np.zeros(3)
        self._press_direction = np.zeros(3)
        self._press_memory = 0
        self._last_force = np.zeros(3)
        self._home = np.asarray(config.home_joints, dtype=float)
        self._shape = (spec.powder.sectors, spec.powder.bands)
        self._initial: np.ndarray | None = None
        self._powder: np.ndarray | None = None
        self._jammed = False
        self._set_up(robot)
        self._identity = franky.Affine()

    def _set_up(self, robot: franky.Robot) -> None:
        """What the run needs of a connection: collision thresholds, the blade tip as the end effector."""
        config = self.config
        with franky_errors("configuring the arm"):
            robot.relative_dynamics_factor = 1.0  # each motion gives its own (moves and steps differ)
            robot.set_collision_behavior([config.collision_torque_nm] * 7, [config.collision_force_n] * 6)
            tcp = config.tcp_offset or (0.0, 0.0, self.spec.scraper.length)
            ne_t_ee = np.eye(4)
            ne_t_ee[:3, 3] = tcp
            robot.set_ee(ne_t_ee.flatten(order="F").tolist())
            self._f_t_ee = robot.state.F_T_NE * franky.Affine(list(tcp))
            self._model = robot.model

    def _reconnect(self) -> None:
        """A new connection to the same arm (after the old one was lost), set up as the first was.

        libfranka serves one client at a time and a lost connection never comes back, so the old
        ``franky.Robot`` is dropped for a new one; the rig's side channel reconnects on its next request.
        Raises :class:`RobotUnreachable` while the arm is still gone.
        """
        robot, gripper = connect_franka(self.config)
        self.robot = robot
        if self.gripper is not None:
            self.gripper = gripper
        if isinstance(self.wrench_source, ExternalWrench):
            self.wrench_source.robot = robot
        if self.rig is not None:
            self.rig.close()  # a socket to a rig process that died answers nothing: connect anew
        self._set_up(robot)
        logger.info("reconnected to the arm at %s", self.config.address)

    # -- frames ---------------------------------------------------------------------------------
    @property
    def _task_yaw(self) -> float:
        turned = self._rotation if self.config.vial_turning is VialTurning.robot else 0.0
        return self.config.vial_yaw - math.pi / 2 - turned

    @property
    def _task_rotation(self) -> np.ndarray:
        return _rz(self._task_yaw)

    @property
    def _tool_rotation(self) -> np.ndarray:
        yaw = (self._task_yaw + math.pi / 2) % math.pi - math.pi / 2  # the blade is symmetric: yaw modulo pi
        return _rz(yaw) @ TOOL_DOWN

    def _task_origin(self) -> np.ndarray:
        """Where the task frame's origin (the simulation's world origin) lies in the base frame (lifted
        by ``dry_run_height_m`` in a dry run: the arm then scrapes the air above the vial)."""
        origin = np.asarray(self.config.vial_floor_centre) - self._task_rotation @ floor_centre(self.spec.vial)
        return origin + np.array([0.0, 0.0, self.config.dry_run_height_m])

    def to_task(self, point: np.ndarray) -> np.ndarray:
        return self._task_rotation.T @ (np.asarray(point) - self._task_origin())

    def to_base(self, point: np.ndarray) -> np.ndarray:
        return self._task_origin() + self._task_rotation @ np.asarray(point)

    # -- kinematics -----------------------------------------------------------------------------
    def _joints(self) -> np.ndarray:
        return np.asarray(self.robot.current_joint_positions, dtype=float)

    def _pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pose = self._model.pose(franky.Frame.EndEffector, q, self._f_t_ee, self._identity)
        return np.asarray(pose.translation), np.asarray(pose.matrix)[:3, :3]

    def _ik_step(self, q: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Joints that move the blade tip to ``target`` (base frame) with the tool vertical: one damped
        least-squares step at ``q``, a pull towards the home joints in the null space, within limits."""
        position, rotation = self._pose(q)
        jac = np.asarray(self._model.zero_jacobian(franky.Frame.EndEffector, q, self._f_t_ee, self._identity))
        error = np.concatenate([target - position, _rotation_error(self._tool_rotation, rotation)])
        inverse = jac.T @ np.linalg.inv(jac @ jac.T + _DAMPING * np.eye(6))
        step = inverse @ error + (np.eye(7) - inverse @ jac) @ (_POSTURE_GAIN * (self._home - q))
        return np.clip(q + step, _LOWER, _UPPER)

    def _ik(self, target: np.ndarray, q: np.ndarray | None = None, iterations: int = 200) -> np.ndarray:
        q = self._joints() if q is None else q
        for _ in range(iterations):
            q = self._ik_step(q, target)
            position, rotation = self._pose(q)
            turn = np.linalg.norm(_rotation_error(self._tool_rotation, rotation))
            if np.linalg.norm(position - target) < 1e-5 and turn < 1e-4:
                return q
        where = np.round(target, 4).tolist()
        raise RobotFault(f"no joint angles put the blade tip at {where} (base frame): is it out of reach?")

    def _tcp(self) -> np.ndarray:
        return np.asarray(self.robot.current_cartesian_state.pose.end_effector_pose.translation, dtype=float)

    # -- waiting on the robot's clock ----------------------------------------------------------------
    def _robot_time(self) -> float:
        return float(self.robot.state.time.to_sec())

    def _wait_robot_time(self, seconds: float, doing: str) -> None:
        """Until ``seconds`` of robot time have passed (the simulator may run slower than the wall)."""
        end = self._robot_time() + seconds
        deadline = time.monotonic() + self.config.step_timeout_s + seconds
        while self._robot_time() < end:
            self.robot.poll_motion()  # raises what the motion's control loop raised
            if time.monotonic() > deadline:
                raise RobotUnreachable(
                    f"robot unreachable while {doing}: its clock did not advance for {self.config.step_timeout_s:g} s"
                )
            time.sleep(0.002)

    def _move_joints(self, q: np.ndarray, doing: str) -> None:
        """A joint motion to ``q``, to its end; a robot that never gets there is unreachable or faulty."""
        factor = self.config.relative_dynamics_factor
        with franky_errors(doing):
            self.robot.move(franky.JointMotion(q.tolist(), relative_dynamics_factor=factor), asynchronous=True)
            deadline = time.monotonic() + 120.0
            while not self.robot.join_motion(timeout=0.5):
                if time.monotonic() > deadline:
                    raise RobotUnreachable(f"robot unreachable while {doing}: the motion did not end in 120 s")

    def _move_tcp(self, target: np.ndarray, doing: str, settle: bool = False) -> bool:
        """The blade tip to ``target``; with ``settle``, also until it is there within 1 mm (a joint
        motion ends on its trajectory's clock, and an arm that lags it is still on its way): for the
        tool holder, whose bores leave the scraper a couple of millimetres. Whether it got there
        (always True without ``settle``)."""
        for _ in range(3 if settle else 1):
            with franky_errors(doing):
                q = self._ik(target)
            self._move_joints(q, doing)
            if not settle:
                return True
            with franky_errors(doing):
                for _ in range(25):  # up to 1 s of robot time for the arm to catch up
                    if np.linalg.norm(self._tcp() - target) < _HOLDER_TOLERANCE:
                        return True
                    self._wait_robot_time(0.04, doing)
        logger.warning(
            "%s: the blade tip stopped %.1f mm from its place", doing, 1e3 * np.linalg.norm(self._tcp() - target)
        )
        return False

    def _lift_out(self, doing: str) -> None:
        """Straight up above the rim, when the blade is in or near the vial."""
        clear_z = self.config.vial_floor_centre[2] + self.spec.vial.height + _CLEARANCE
        with franky_errors(doing):
            tcp = self._tcp()
        if tcp[2] < clear_z - 1e-3:
            self._move_tcp(np.array([tcp[0], tcp[1], clear_z]), doing)

    # -- tool and vial ------------------------------------------------------------------------
    def take_tool(self) -> None:
        if self.config.tool_mount is ToolMount.flange:
            self.tool_in_hand = True
            return
        self._visit_holder(grasp=True)
        self.tool_in_hand = True

    def return_tool(self) -> None:
        if self.config.tool_mount is ToolMount.flange:
            return
        self._visit_holder(grasp=False)
        self.tool_in_hand = False

    def _visit_holder(self, grasp: bool) -> None:
        holder = self.config.holder_pose
        assert holder is not None and self.gripper is not None, "FrankaConfig validates the holder and the gripper"
        doing = "taking the scraper" if grasp else "returning the scraper"
        self._lift_out(doing)
        saved = self._rotation
        place = np.asarray(holder.position)
        above = place + np.array([0.0, 0.0, self.config.holder_approach])
        with franky_errors(doing):
            if grasp:
                self.gripper.move(0.04, 0.05)
        # Over the holder's bore first, then straight down: an arm that lags its motion (a busy
        # controller) would otherwise come down on the bore's rim.
        for _ in range(_HOLDER_TRIES):
            self._move_tcp(above, doing, settle=True)
            if self._move_tcp(place, doing, settle=True):
                break
        else:
            with franky_errors(doing):
                off = 1e3 * float(np.linalg.norm(self._tcp() - place))
            self._move_tcp(above, doing)
            held = "it was not taken" if grasp else "it is still in the hand, held: put it in its holder by hand"
            raise RobotFault(
                f"{doing}: the blade tip could not be brought to its holder place ({off:.1f} mm from it after "
                f"{_HOLDER_TRIES} tries); {held}"
            )
        with franky_errors(doing):
            if grasp:
                width = 2 * self.spec.scraper.handle_radius
                force = self.config.grasp_force_n
                held = self.gripper.grasp(width, 0.05, force, epsilon_inner=0.004, epsilon_outer=0.004)
                if not held:
                    raise RobotFault("the gripper did not close on the scraper's handle: is it in its holder?")
            else:
                self.gripper.move(0.04, 0.05)
        self._move_tcp(above, doing)
        self._rotation = saved

    def rotate_vial(self, angle: float) -> None:
        if self.turntable is not None and self.config.vial_turning is VialTurning.turntable:
            with franky_errors("turning the vial"):
                self.turntable.rotate(angle)
        self._rotation = (self._rotation + angle) % (2 * math.pi)

    def vial_rotation(self) -> float:
        return self._rotation

    # -- motion ----------------------------------------------------------------------------------
    def start_pass(self, seed: int, region: int, pass_index: int) -> Feedback:
        if not self.tool_in_hand:
            raise RuntimeError("start_pass without the scraper in hand: call take_tool first")
        start_task = floor_centre(self.spec.vial) + np.asarray(self.spec.start.low)
        start = self.to_base(start_task)
        with franky_errors("going to the start pose"):
            tcp = self._tcp()
            _, rotation = self._pose(self._joints())
        turned = np.linalg.norm(_rotation_error(self._tool_rotation, rotation)) > 0.02
        if np.linalg.norm(tcp - start) > 0.01 or turned:
            self._lift_out("going to the start pose")
            clear = start.copy()
            clear[2] = self.config.vial_floor_centre[2] + self.spec.vial.height + _CLEARANCE
            self._move_tcp(clear, "going to the start pose")
        self._move_tcp(start, "going to the start pose")
        self._start = start
        self.goal = self._sample_goal(np.random.default_rng(seed))
        self._press_memory = 0
        self._tare()
        with franky_errors("reading the arm"):
            return self._feedback(*self._probe())

    def _sample_goal(self, rng: np.random.Generator) -> np.ndarray:
        """As the simulated task draws it: near the wall in front of the tool, at the bottom (task frame)."""
        vial = self.spec.vial
        half = vial.inner_radius * math.sin(self.spec.region_angle / 2)
        x = float(rng.uniform(-half, half))
        y = wall_reach_y(self.spec, x)
        z = float(rng.uniform(*self.spec.goal_height))
        return floor_centre(vial) + np.array([x, y - 0.0003, z])

    def _tare(self) -> None:
        """The wrench source's free-space bias, at the start pose, before the blade touches anything."""
        with franky_errors("taring the force reading"):
            readings = []
            for _ in range(self.config.bias_samples):
                readings.append(self.wrench_source.read())
                time.sleep(0.002)
        self._bias = np.mean(readings, axis=0)

    def step(self, action: np.ndarray) -> Feedback:
        action = self._limit_press(np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0))
        with franky_errors("scraping"):
            q = self._joints()
            tcp, _ = self._pose(q)
            target = tcp + self._task_rotation @ (action * self.max_step)
            motion = franky.JointMotion(
                self._ik_step(q, target).tolist(),
                relative_dynamics_factor=self.config.step_dynamics_factor,
                return_when_finished=False,
            )
            motion.add_reaction(self._backstop(q, tcp))
            self.robot.move(motion, asynchronous=True)
            self._wait_robot_time(self.control_period, "scraping")
            return self._feedback(*self._probe())

    def _backstop(self, q: np.ndarray, tcp: np.ndarray) -> franky.Reaction:
        """libfranka's own retreat: |Fz| (this pass's bias removed) over ``backstop_force_n`` replaces
        the step's motion, in the real-time loop, by a lift of ``backstop_retreat_m``."""
        fz = franky.Measure.FORCE_Z - float(self._bias[2])
        limit = self.config.backstop_force_n
        lift = self._ik_step(q, tcp + np.array([0.0, 0.0, self.config.backstop_retreat_m]))
        retreat = franky.JointMotion(lift.tolist(), relative_dynamics_factor=self.config.step_dynamics_factor)
        reaction = franky.Reaction((fz > limit) | (fz < -limit), retreat)
        fired = self._backstop_fired  # not a bound method: franky would hold the robot in a cycle GC cannot see
        reaction.register_callback(lambda state, rel, abs_time: fired.append(float(abs_time.to_sec())))
        return reaction

    @property
    def backstop_fired(self) -> int:
        """How many times libfranka's real-time force reaction lifted the tool."""
        return len(self._backstop_fired)

    def _limit_press(self, action: np.ndarray) -> np.ndarray:
        """The simulated robot's press cap (``SimulatedScrapingRobot._limit_press``), on the measured
        force: towards the wall no faster than the clearance the vial's geometry leaves, and the part of
        an action that presses into what the tool touches capped near ``press_force_n``.

        .. warning:: ``NEWTONS_PER_ACTION`` is the pybullet arm's stiffness against glass; a real arm's
           (and the MuJoCo rig's) differs, so the cap holds the force near, not at, ``press_force_n``.
        """
        if self.press_force_n is None:  # the cap off: the policy's action as it is ("off" means off)
            return action
        tcp = self.to_task(self._tcp())
        local = tcp - floor_centre(self.spec.vial)
        vial = self.spec.vial
        inside = math.hypot(local[0], local[1]) < vial.inner_radius and 0.0 <= local[2] <= vial.height
        action = action.copy()
        if inside:
            clearance = max(wall_reach_y(self.spec, float(local[0])) - float(local[1]) - _CLEARANCE_MARGIN, 0.0)
            action[1] = min(action[1], max(clearance / self.max_step, 0.2))
        force = self._last_force * np.array([1.0, 1.0, 0.0])
        magnitude = float(np.linalg.norm(force))
        if magnitude > 1e-6:
            self._press_direction = -force / magnitude
            self._press_memory = _PRESS_MEMORY_STEPS
        elif self._press_memory > 0:
            self._press_memory -= 1
        else:
            return action
        pressing = float(action @ self._press_direction)
        allowed = self.press_force_n / NEWTONS_PER_ACTION * (self.press_force_n / max(magnitude, self.press_force_n))
        if pressing > allowed:
            action = action - (pressing - allowed) * self._press_direction
        return np.clip(action, -1.0, 1.0)

    def retreat_step(self) -> Feedback:
        with franky_errors("retreating"):
            tcp = self._tcp()
        delta = self._start - tcp
        if tcp[2] < self._start[2] - 0.002:  # up first, never sideways through the glass
            delta[:2] = 0.0
        return self.step(np.clip(self._task_rotation.T @ delta / self.max_step, -1.0, 1.0))

    def distance_to_start(self) -> float:
        with franky_errors("reading the arm"):
            return float(np.linalg.norm(self._tcp() - self._start))

    def hold(self) -> None:
        with franky_errors("holding still"):
            hold = franky.JointMotion(
                self._joints().tolist(), relative_dynamics_factor=self.config.step_dynamics_factor
            )
            self.robot.move(hold, asynchronous=True)

    def rehome(self) -> None:
        """Clear the arm's errors (after the operator freed the tool), lift out of the vial, go home.

        After a lost connection (the arm or its control box restarted, a cable replugged), connect
        again first; an arm still gone raises :class:`RobotUnreachable` (the run asks again).
        """
        try:
            with franky_errors("recovering from errors"):
                self.robot.recover_from_errors()
        except RobotUnreachable as lost:
            logger.info("re-homing: the connection is lost (%s): connecting again", lost)
            self._reconnect()
            with franky_errors("recovering from errors"):
                self.robot.recover_from_errors()
        self._lift_out("re-homing")
        self._move_joints(self._home, "re-homing")

    # -- readings --------------------------------------------------------------------------------
    def _probe(self) -> tuple[float, float]:
        """Powder removed since the last probe and the vial's tilt: the rig's, or unmeasured."""
        if self.rig is None:
            return 0.0, math.nan
        reply = self.rig.request("probe")
        return float(reply["removed"]), float(reply["tilt"])

    def powder_map(self) -> np.ndarray:
        if self.rig is None:
            return np.full(self._shape, np.nan)
        try:
            self._powder = np.asarray(self.rig.request("powder")["cells"], dtype=float)
        except RigChannelError as err:
            if self._powder is None:
                raise RobotUnreachable(f"rig unreachable while reading the powder map: {err}") from err
            # The rig is gone (the run fails on it): its summary shows the last map the rig sent.
            logger.warning("powder map: the rig's last reading, as the rig no longer answers (%s)", err)
        return self._powder.copy()

    def initial_powder(self) -> np.ndarray:
        if self.rig is None:
            return np.full(self._shape, np.nan)
        if self._initial is None:
            with franky_errors("reading the powder map"):
                self._initial = np.asarray(self.rig.request("powder")["initial"], dtype=float)
        return self._initial.copy()

    def _feedback(self, removed: float, tilt: float) -> Feedback:
        q = self._joints()
        tcp_base = self._tcp()
        wrench = self.wrench_source.read() - self._bias
        force = self._task_rotation.T @ wrench[:3]
        self._last_force = force
        tcp = self.to_task(tcp_base)
        goal = self.goal if self.goal is not None else tcp
        wall_contact = math.hypot(force[0], force[1]) >= self.config.contact_force_n
        _, rotation = self._pose(q)
        return Feedback(
            observation={
                "observation": np.concatenate([tcp, np.tanh(force / FORCE_SCALE)]).astype(np.float32),
                "achieved_goal": tcp.astype(np.float32),
                "desired_goal": goal.astype(np.float32),
            },
            tcp=tcp,
            tcp_orientation=_matrix_to_quaternion(self._task_rotation.T @ rotation),
            force=force,
            wall_contact=wall_contact,
            reached_goal=bool(wall_contact and np.linalg.norm(tcp - goal) < self.spec.reward.distance_threshold),
            powder_removed=removed,
            joint_angles=q,
            vial_tilt=tilt,
        )

    # -- the simulated rig's fault (tests; a real arm has no such switch) ----------------------------
    def jam_tool(self) -> None:
        self._require_rig().request("jam")
        self._jammed = True

    def free_tool(self) -> None:
        self._require_rig().request("unjam")
        self._jammed = False

    def _require_rig(self) -> RigChannel:
        if self.rig is None:
            raise RuntimeError("only the simulated rig can jam the scraper: a real arm has no such switch")
        return self.rig

    def close(self) -> None:
        """Stop the arm and let go of the connection (libfranka serves one client at a time)."""
        try:
            self.robot.stop()
        except franky.Exception as err:  # the connection may be gone already: nothing left to stop
            logger.info("stopping the arm on close: %s", err)
        if self.rig is not None:
            self.rig.close()
        # The connection closes with the last reference to franky's Robot: drop ours now.
        del self.robot, self.gripper, self._model, self.wrench_source

    def __enter__(self) -> FrankaScrapingRobot:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def _matrix_to_quaternion(m: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of a rotation matrix."""
    w = math.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2, m[2, 1] - m[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2, m[0, 2] - m[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2, m[1, 0] - m[0, 1])
    return np.array([x, y, z, w])


def connect_franka(config: FrankaConfig) -> tuple[franky.Robot, franky.Gripper | None]:
    """A connection to the arm (errors cleared) and, when it has one, to its gripper."""
    realtime = franky.RealtimeConfig.Enforce if config.realtime is Realtime.enforce else franky.RealtimeConfig.Ignore
    with franky_errors(f"connecting to {config.address}"):
        robot = franky.Robot(config.address, realtime_config=realtime)
        robot.recover_from_errors()
        gripper = franky.Gripper(config.address) if config.gripper else None
    return robot, gripper


def open_franka_robot(
    config: FrankaConfig,
    spec: TaskSpec,
    press_force_n: float | None = PRESS_FORCE_N,
    wrench_source: Callable[[franky.Robot], WrenchSource] | None = None,
    turntable: Turntable | None = None,
) -> FrankaScrapingRobot:
    """Connect to the arm (and, in simulation, to the rig's side channel) and set it up for scraping.

    ``wrench_source``: builds the force source for ``ft_sensor`` (a real flange sensor's driver);
    without it, ``ft_sensor`` reads the simulated rig's sensor. Close the robot (or use it as a
    context manager) when the run is done.
    """
    robot, gripper = connect_franka(config)
    address = config.side_channel_address
    rig = RigChannel(*address, timeout_s=config.step_timeout_s) if address is not None else None
    source: WrenchSource | None = None
    if config.wrench_source is WrenchSourceKind.ft_sensor:
        if wrench_source is not None:
            source = wrench_source(robot)
        elif rig is not None:
            source = RigForceSensor(rig)
        else:
            raise ValueError("wrench_source 'ft_sensor' needs a sensor driver (open_franka_robot's wrench_source)")
    if config.vial_turning is VialTurning.turntable and turntable is None:
        if rig is None:
            raise ValueError("vial_turning 'turntable' needs a Turntable (open_franka_robot's turntable)")
        turntable = RigTurntable(rig)
    return FrankaScrapingRobot(config, spec, robot, gripper, source, rig, turntable, press_force_n)


__all__ = [
    "ExternalWrench",
    "FrankaScrapingRobot",
    "RigForceSensor",
    "RigTurntable",
    "Turntable",
    "WrenchSource",
    "connect_franka",
    "franky_errors",
    "open_franka_robot",
]
