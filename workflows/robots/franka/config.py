"""How a Franka Panda/FR3 scraping cell is set up: :class:`FrankaConfig`, validated before anything
moves, with errors that name the field.

Frames: every pose is in the robot's base frame (libfranka's ``O``), metres and radians. The vial's
frame has its origin at the centre of the inner floor, z up, and its local +x axis at
``vial_yaw`` about the base z axis (the powder map's sector 0 faces that way, as in the simulation).
The defaults put the vial where the pybullet simulation has it relative to the arm (0.5 m in front of
the base, its sector 0 facing the tool at region 0), so that region 0's task frame is parallel to the
base frame.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Annotated, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

Vec3 = tuple[float, float, float]
Joints7 = tuple[float, float, float, float, float, float, float]
Coordinate = Annotated[float, Field(ge=-2.0, le=2.0)]
Force = Annotated[float, Field(gt=0.0, le=200.0)]

# The FR3's joint limits (rad), those libfranka refuses a target outside of.
JOINT_LOWER = (-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159)
JOINT_UPPER = (2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159)
# Tool down above the vial, elbow up: where a run starts and where ``rehome`` goes.
HOME_JOINTS: Joints7 = (0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785)


class Realtime(StrEnum):
    """libfranka's real-time check: a real arm needs a real-time kernel; the simulator runs without."""

    enforce = "enforce"
    ignore = "ignore"


class WrenchSourceKind(StrEnum):
    """Where the force on the scraper is read."""

    external_wrench = "external_wrench"  # libfranka's O_F_ext_hat_K, tared at the start of each pass
    ft_sensor = "ft_sensor"  # a force-torque sensor on the flange (a WrenchSource)


class VialTurning(StrEnum):
    """How a run turns to the next region of the wall."""

    robot = "robot"  # the arm moves round the vial's axis by one region (the vial stays in its rack)
    turntable = "turntable"  # a turntable turns the vial (a Turntable); the arm stays put


class ToolMount(StrEnum):
    """How the scraper is held: taken from its holder by the gripper, or bolted to the flange."""

    gripper = "gripper"
    flange = "flange"


class Pose(BaseModel):
    """A tool pose in the base frame: the blade tip's position and the tool's yaw (tool pointing down)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    position: tuple[Coordinate, Coordinate, Coordinate]
    yaw: Annotated[float, Field(ge=-math.pi, le=math.pi, description="Tool yaw about the base z axis, rad.")] = 0.0


class FrankaConfig(BaseModel):
    """One Franka scraping cell: where the arm is, what it holds, where the vial stands, and its limits."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    address: Annotated[str, Field(min_length=1, max_length=253, description="Host or IP of the robot (FCI).")]
    realtime: Realtime = Realtime.enforce
    vial_floor_centre: Annotated[
        tuple[Coordinate, Coordinate, Coordinate],
        Field(description="Centre of the vial's inner floor in the robot base frame, m."),
    ] = (0.5, 0.0, 0.0015)
    vial_yaw: Annotated[
        float, Field(ge=-2 * math.pi, le=2 * math.pi, description="Yaw of the vial's local +x axis in the base frame.")
    ] = math.pi / 2
    tcp_offset: Annotated[
        tuple[Coordinate, Coordinate, Coordinate] | None,
        Field(
            description="Blade tip in the nominal end-effector frame (the hand's TCP), m; null: "
            "(0, 0, scraper.length), the scraper held at its grasp point."
        ),
    ] = None
    tool_mount: ToolMount = ToolMount.gripper
    holder_pose: Annotated[
        Pose | None, Field(description="Where the blade tip is when the scraper stands in its holder.")
    ] = Pose(position=(0.45, -0.25, 0.12))
    holder_approach: Annotated[float, Field(gt=0.0, le=0.5, description="Approach height, m.")] = 0.12
    grasp_force_n: Annotated[float, Field(gt=0.0, le=70.0)] = 20.0
    home_joints: Joints7 = HOME_JOINTS
    relative_dynamics_factor: Annotated[
        float,
        Field(gt=0.0, le=1.0, description="Scales libfranka's velocity, acceleration and jerk limits for moves."),
    ] = 0.2
    step_dynamics_factor: Annotated[
        float,
        Field(
            gt=0.0,
            le=1.0,
            description="The same for the control steps: a step moves at most max_step, so its speed is bounded by "
            "max_step / control_period_s; lower limits leave the arm short of the step's target.",
        ),
    ] = 1.0
    control_period_s: Annotated[
        float, Field(ge=0.005, le=0.5, description="Seconds of robot time per control step (the sim's 25 Hz).")
    ] = 0.04
    max_step: Annotated[
        float, Field(gt=0.0, le=0.01, description="Blade-tip move per unit of action per control step, m.")
    ] = 0.0025
    force_limit_n: Annotated[Force, Field(description="|Fz| that cuts a pass (the software retreat), N.")] = 20.0
    backstop_force_n: Annotated[
        Force, Field(description="|Fz| at which the real-time reaction retreats the tool on its own, N.")
    ] = 25.0
    backstop_retreat_m: Annotated[float, Field(gt=0.0, le=0.05, description="How far the backstop lifts, m.")] = 0.01
    collision_force_n: Annotated[
        Force, Field(description="libfranka's Cartesian collision threshold (reflex), N; above the backstop.")
    ] = 40.0
    collision_torque_nm: Annotated[
        float, Field(gt=0.0, le=100.0, description="libfranka's joint collision threshold (reflex), Nm.")
    ] = 40.0
    wrench_source: WrenchSourceKind = WrenchSourceKind.external_wrench
    bias_samples: Annotated[int, Field(ge=1, le=1000, description="Readings averaged to tare the wrench.")] = 20
    contact_force_n: Annotated[
        float, Field(gt=0.0, le=20.0, description="Horizontal force above which the blade counts as on the wall, N.")
    ] = 0.3
    vial_turning: VialTurning = VialTurning.robot
    gripper: Annotated[bool, Field(description="Whether the arm has a Franka Hand to use.")] = True
    side_channel: Annotated[
        str | None,
        Field(
            description="host:port of a franky-sim rig's side channel (simulation only: the powder map and "
            "fault controls); null on a real arm, whose run reports the powder as not measured."
        ),
    ] = None
    dry_run_height_m: Annotated[
        float,
        Field(
            ge=0.0,
            le=0.3,
            description="Lift the whole task (starts, goals, the policy's frame) this far above the vial: 0 for a "
            "run; e.g. 0.1 for the first test of a new cell, every motion of a run in the air above the vial.",
        ),
    ] = 0.0
    connect_timeout_s: Annotated[float, Field(gt=0.0, le=600.0)] = 30.0
    step_timeout_s: Annotated[
        float,
        Field(gt=0.0, le=600.0, description="Wall seconds without robot time advancing: the robot is unreachable."),
    ] = 5.0

    @model_validator(mode="after")
    def _limits_ordered(self) -> Self:
        if not self.force_limit_n < self.backstop_force_n:
            raise ValueError(
                f"backstop_force_n ({self.backstop_force_n} N) must be above force_limit_n ({self.force_limit_n} N): "
                "the real-time reaction backs up the software retreat, it must not pre-empt it"
            )
        if not self.backstop_force_n < self.collision_force_n:
            raise ValueError(
                f"collision_force_n ({self.collision_force_n} N) must be above backstop_force_n "
                f"({self.backstop_force_n} N) and force_limit_n ({self.force_limit_n} N): a libfranka reflex stops the "
                "arm, so it must only fire when both retreats failed"
            )
        for i, (q, lo, hi) in enumerate(zip(self.home_joints, JOINT_LOWER, JOINT_UPPER, strict=True)):
            if not lo <= q <= hi:
                raise ValueError(f"home_joints[{i}] ({q} rad) is outside the joint's range [{lo}, {hi}]")
        if self.tool_mount is ToolMount.gripper and not self.gripper:
            raise ValueError("tool_mount 'gripper' needs gripper: true (or mount the scraper on the flange)")
        if self.tool_mount is ToolMount.gripper and self.holder_pose is None:
            raise ValueError("holder_pose is required with tool_mount 'gripper': where does the scraper stand?")
        if self.side_channel is not None:
            host, _, port = self.side_channel.rpartition(":")
            if not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise ValueError(f"side_channel {self.side_channel!r} must be host:port, e.g. 127.0.0.1:21337")
        return self

    @property
    def side_channel_address(self) -> tuple[str, int] | None:
        if self.side_channel is None:
            return None
        host, _, port = self.side_channel.rpartition(":")
        return host, int(port)
