"""The scraping task: the vial and its powder, the goal at the bottom of the vial, reward and success."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import pybullet
from panda_gym.envs.core import Task

from workflows.envs.config import ForceBandSpec, RewardVariant, TaskSpec, VialSpec
from workflows.envs.powder import PowderMap
from workflows.envs.sim import ScrapeSim
from workflows.envs.world import VIAL_BASE_YAW, VIAL_POSITION, floor_centre, wall_reach_y

# Centre of mass of the glass, above the inner floor (pybullet places and reports bodies by it).
_COM_HEIGHT_FRACTION = 0.4
R_CONTACT = -1.0
R_VIAL = -0.1
# A contact whose normal is within ~45 degrees of horizontal is on the wall, not the floor or rim.
_WALL_NORMAL_MAX_Z = 0.7
_MIN_COLLISION_WALL = 0.006
_MAX_COMPOUND = 16
_IDENTITY = (0.0, 0.0, 0.0, 1.0)


class ScraperTool(Protocol):
    """What the task needs to know about the tool: where its tip is and which body/link the blade is."""

    body_id: int
    blade_link: int

    def get_tcp_position(self) -> np.ndarray: ...


def force_band_term(force: np.ndarray, band: ForceBandSpec) -> np.ndarray:
    """``R_force`` of :class:`~workflows.envs.config.ForceBandSpec` for forces of shape ``(..., 3)``, N.

    Only the force goes in (the true contact force stored in ``info["force"]``), so it is as valid
    on a relabelled transition from the past as on the step that produced it.
    """
    force = np.asarray(force, dtype=np.float64)
    normal = np.hypot(force[..., 0], force[..., 1])  # the wall's normal is horizontal
    magnitude = np.linalg.norm(force, axis=-1)
    light = np.where(normal > 0.0, np.clip((band.min_normal_n - normal) / band.min_normal_n, 0.0, 1.0), 0.0)
    over = np.clip((magnitude - band.max_n) / (band.limit_n - band.max_n), 0.0, 1.0)
    return -band.w_light * light - band.w_over * over - band.w_limit * (magnitude > band.limit_n)


@dataclass
class StepReport:
    """Goal-independent facts about the last control step (they go to ``info``)."""

    wall_contact: bool
    wall_force: float
    inside: bool
    outside_below_rim: bool  # the tip beside the vial, lower than its rim (outside the glass)
    vial_displacement: float
    vial_tilt: float
    powder_removed: float


def create_vial(sim: ScrapeSim, spec: VialSpec, position: np.ndarray) -> int:
    """A hollow glass tube with a floor, as one compound rigid body; its frame is the inner floor centre."""
    client = sim.physics_client
    n = spec.segments
    r, t, h = spec.inner_radius, spec.wall_thickness, spec.height

    # Collision walls are thicker than the glass, outwards only: a thin blade pressed hard against a
    # 1 mm box can tunnel through it, and nothing ever touches the outer skin of a vial in a rack.
    def ring(thickness: float) -> tuple[list[list[float]], list[list[float]], list[list[float]]]:
        # Each flat segment's chord is slightly widened so neighbours overlap and leave no gap.
        half_chord = (r + thickness) * math.tan(math.pi / n) * 1.05
        extents, positions, orientations = [], [], []
        for k in range(n):
            phi = 2 * math.pi * k / n
            extents.append([thickness / 2, half_chord, h / 2])
            positions.append([(r + thickness / 2) * math.cos(phi), (r + thickness / 2) * math.sin(phi), h / 2])
            orientations.append(list(client.getQuaternionFromEuler([0, 0, phi])))
        floor = r + thickness
        extents.append([floor * 0.8, floor * 0.8, spec.floor_thickness / 2])
        positions.append([0.0, 0.0, -spec.floor_thickness / 2])
        orientations.append([0.0, 0.0, 0.0, 1.0])
        return extents, positions, orientations

    # pybullet caps a compound shape at 16 children: the ring is split into chunks, the first on the
    # base and the others on links held by fixed joints (one rigid body all the same).
    collision_parts: list[int] = []
    visual_parts: list[int] = []
    kinds = (
        (max(t, _MIN_COLLISION_WALL), collision_parts, client.createCollisionShapeArray, "collision"),
        (t, visual_parts, client.createVisualShapeArray, "visual"),
    )
    for thickness, parts, create, kind in kinds:
        extents, positions, orientations = ring(thickness)
        for first in range(0, len(extents), _MAX_COMPOUND):
            chunk = slice(first, first + _MAX_COMPOUND)
            frames = {f"{kind}FramePositions": positions[chunk], f"{kind}FrameOrientations": orientations[chunk]}
            parts.append(
                create(shapeTypes=[client.GEOM_BOX] * len(extents[chunk]), halfExtents=extents[chunk], **frames)
            )
    links = len(collision_parts) - 1
    part_mass = spec.mass / len(collision_parts)
    com = [0.0, 0.0, h * _COM_HEIGHT_FRACTION]
    body = client.createMultiBody(
        baseMass=0.0 if spec.in_rack else part_mass,
        baseCollisionShapeIndex=collision_parts[0],
        baseVisualShapeIndex=visual_parts[0],
        basePosition=[position[0], position[1], position[2] + spec.floor_thickness + com[2]],
        baseOrientation=client.getQuaternionFromEuler([0, 0, VIAL_BASE_YAW]),
        baseInertialFramePosition=com,
        linkMasses=[0.0 if spec.in_rack else part_mass] * links,
        linkCollisionShapeIndices=collision_parts[1:],
        linkVisualShapeIndices=visual_parts[1:],
        linkPositions=[[0.0, 0.0, 0.0]] * links,
        linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * links,
        linkInertialFramePositions=[com] * links,
        linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * links,
        linkParentIndices=[0] * links,
        linkJointTypes=[client.JOINT_FIXED] * links,
        linkJointAxis=[[0.0, 0.0, 1.0]] * links,
    )
    for link in range(-1, links):
        client.changeVisualShape(body, link, rgbaColor=[0.75, 0.88, 0.95, 0.35], specularColor=[0.9, 0.9, 0.9])
        client.changeDynamics(body, link, lateralFriction=spec.friction, spinningFriction=0.001)
    sim._bodies_idx["vial"] = body
    return body


class Scrape(Task):
    """Reach a target at the bottom of the vial while keeping the blade on the wall.

    Reward (the paper's equation): ``R = R_goal + w0 * R_contact + w1 * R_vial`` with
    ``R_goal = -||goal - achieved||`` (in ``reward.distance_unit``, centimetres by default),
    ``R_contact = -1`` while the TCP is inside the vial and the blade does not touch the wall,
    ``R_vial = -0.1`` once the vial has moved more than 2 cm. ``reward.variant="force_band"`` adds
    ``R_force`` (:func:`force_band_term`), from the true contact force in ``info["force"]``;
    ``reward.outside_penalty`` makes ``R_contact`` due below the rim outside the glass too.

    With ``spec.randomisation.vial`` on, each episode has a vial of its own (:attr:`vial`), rebuilt
    at reset where its shape, mass or rack differ: the goal, the inside test and the contacts follow
    it. Its position error moves the vial, not the start or the goal: those stay where the robot
    believes the vial is, as on a real bench.

    .. warning:: ``compute_reward`` is called by HER on relabelled batches from the past, so it never
       reads the simulator: the contact and vial terms of each transition travel in its ``info``
       (train with ``copy_info_dict=True``).
    """

    def __init__(self, sim: ScrapeSim, tool: ScraperTool, spec: TaskSpec) -> None:
        self.sim: ScrapeSim
        super().__init__(sim)
        self.spec = spec
        self.tool = tool
        self.vial = spec.vial  # this episode's vial (the spec's unless randomised)
        self.vial_offset = np.zeros(3)  # where it stands off its nominal place (position error)
        self.vial_id: int | None = create_vial(sim, spec.vial, VIAL_POSITION)
        self.powder = PowderMap(spec.powder)
        self.vial_rotation = 0.0
        self.start_position = np.zeros(3)
        self._vial_home = np.zeros(3)
        self._prev_tip = np.zeros(3)
        self._blade_half_angle = math.asin(min(1.0, spec.scraper.blade_width / 2 / spec.vial.inner_radius))
        self.last_report = StepReport(False, 0.0, False, False, 0.0, 0.0, 0.0)
        self.np_random = np.random.default_rng()

    @property
    def rebuilds_vial(self) -> bool:
        """Whether each episode builds a vial body of its own (the env saves its scene without one)."""
        return self.spec.randomisation.vial.changes_body

    @property
    def reward_info_keys(self) -> tuple[str, ...]:
        """The ``info`` fields :meth:`compute_reward` reads (what HER's stored infos must keep)."""
        if self.spec.reward.variant is RewardVariant.force_band:
            return ("r_contact", "r_vial", "force")
        return ("r_contact", "r_vial")

    def remove_vial(self) -> None:
        if self.vial_id is not None:
            self.sim.physics_client.removeBody(self.vial_id)
            del self.sim._bodies_idx["vial"]
            self.vial_id = None

    # -- episode ----------------------------------------------------------------------------
    def reset(self, keep_powder: bool = False) -> None:
        """Sample this episode's vial (when randomised; ``keep_powder``: the same vial goes on), a
        start and a goal; stand the vial upright (with its current rotation)."""
        self._randomise_vial(redraw=not keep_powder)
        self.place_vial_upright()
        if not keep_powder:
            self.powder.reset()
        start = self.spec.start
        offset = self.np_random.uniform(np.array(start.low), np.array(start.high))
        offset[2] += self.vial.height - self.spec.vial.height  # start regions move with the rim
        self.start_position = self.vial_floor_centre() + offset
        self.goal = self._sample_goal()
        self.last_report = StepReport(False, 0.0, False, False, 0.0, 0.0, 0.0)

    def _randomise_vial(self, redraw: bool = True) -> None:
        """Draw this episode's vial from ``spec.randomisation.vial`` (nothing is drawn for what is off);
        without ``redraw``, the last episode's vial is built again (the next pass over the same vial)."""
        if not redraw:
            self._build_vial()
            return
        vary, rng = self.spec.randomisation.vial, self.np_random
        update: dict[str, Any] = {}
        for name in ("inner_radius", "height", "friction", "mass"):
            bounds = getattr(vary, name)
            if bounds is not None:
                update[name] = float(rng.uniform(*bounds))
        if vary.free_probability is not None:
            update["in_rack"] = bool(rng.random() >= vary.free_probability)
        if vary.position_error > 0.0:
            self.vial_offset = np.append(rng.uniform(-vary.position_error, vary.position_error, size=2), 0.0)
        self.vial = self.spec.vial.model_copy(update=update) if update else self.spec.vial
        self._build_vial()

    def _build_vial(self) -> None:
        """Give the scene this episode's vial: a body of its own, or the friction on the one there."""
        if self.rebuilds_vial:
            self.remove_vial()
            self.vial_id = create_vial(self.sim, self.vial, VIAL_POSITION)
        elif self.spec.randomisation.vial.friction is not None and self.vial_id is not None:
            for link in range(-1, self.sim.physics_client.getNumJoints(self.vial_id)):
                self.sim.physics_client.changeDynamics(self.vial_id, link, lateralFriction=self.vial.friction)
        self._blade_half_angle = math.asin(min(1.0, self.spec.scraper.blade_width / 2 / self.vial.inner_radius))

    def _sample_goal(self) -> np.ndarray:
        half = self.vial.inner_radius * math.sin(self.spec.region_angle / 2)
        x = float(self.np_random.uniform(-half, half))
        y = wall_reach_y(self.spec, x, self.vial)  # the blade rests against the wall there
        z = float(self.np_random.uniform(*self.spec.goal_height))
        return self.vial_floor_centre() + np.array([x, y - 0.0003, z])

    def place_vial_upright(self) -> None:
        client = self.sim.physics_client
        vial = self.vial
        place = VIAL_POSITION + self.vial_offset
        position = [place[0], place[1], place[2] + vial.floor_thickness + vial.height * _COM_HEIGHT_FRACTION]
        orientation = client.getQuaternionFromEuler([0, 0, VIAL_BASE_YAW + self.vial_rotation])
        client.resetBasePositionAndOrientation(self.vial_id, position, orientation)
        client.resetBaseVelocity(self.vial_id, [0, 0, 0], [0, 0, 0])
        self._vial_home = self.vial_centre()

    def rotate_vial(self, angle: float) -> None:
        """Turn the vial about its own axis by ``angle`` rad (positive: counter-clockwise from above)."""
        self.vial_rotation = (self.vial_rotation + angle) % (2 * math.pi)
        self.place_vial_upright()

    def begin_episode(self) -> None:
        """Called once the robot stands at the start: the sweep starts from here."""
        self._prev_tip = self.tool.get_tcp_position()

    # -- geometry ---------------------------------------------------------------------------
    def vial_centre(self) -> np.ndarray:
        return np.asarray(self.sim.get_base_pose(self.vial_id)[0])

    def vial_floor_centre(self) -> np.ndarray:
        return floor_centre(self.spec.vial)

    def to_vial_frame(self, point: np.ndarray) -> np.ndarray:
        """A world point in the vial's frame (origin at the inner floor centre, x facing the tool at rotation 0)."""
        pos, orn = self.sim.get_base_pose(self.vial_id)
        # The body's reported position is its centre of mass; shift back to the frame origin.
        inv_pos, inv_orn = pybullet.invertTransform(pos, orn)
        local = np.asarray(pybullet.multiplyTransforms(inv_pos, inv_orn, point.tolist(), [0, 0, 0, 1])[0])
        return local + np.array([0.0, 0.0, self.vial.height * _COM_HEIGHT_FRACTION])

    # -- per step ---------------------------------------------------------------------------
    def update(self, scrape: bool = True) -> StepReport:
        """Read contacts after a control step, scrape the swept powder; returns the step's facts."""
        wall_force = 0.0
        for cp in self.sim.get_contact_points(
            bodyA=self.vial_id, bodyB=self.tool.body_id, linkIndexB=self.tool.blade_link
        ):
            if abs(cp[7][2]) < _WALL_NORMAL_MAX_Z:
                wall_force += cp[9]
        tip = self.tool.get_tcp_position()
        # One read of the vial's pose serves the frame change, the displacement and the tilt.
        pos, orn = self.sim.get_base_pose(self.vial_id)
        inv_pos, inv_orn = pybullet.invertTransform(pos, orn)
        com_offset = self.vial.height * _COM_HEIGHT_FRACTION
        local_tip = pybullet.multiplyTransforms(inv_pos, inv_orn, tip.tolist(), _IDENTITY)[0]
        prev_z = pybullet.multiplyTransforms(inv_pos, inv_orn, self._prev_tip.tolist(), _IDENTITY)[0][2] + com_offset
        tip_z = local_tip[2] + com_offset
        vial = self.vial
        radial = math.hypot(local_tip[0], local_tip[1])
        inside = radial < vial.inner_radius and 0.0 <= tip_z <= vial.height
        removed = 0.0
        if scrape and wall_force >= self.spec.powder.contact_threshold:
            angle = math.atan2(local_tip[1], local_tip[0])
            removed = self.powder.sweep(angle, self._blade_half_angle, prev_z, tip_z)
        self._prev_tip = tip
        axis_z = pybullet.getMatrixFromQuaternion(orn)[8]
        self.last_report = StepReport(
            wall_contact=wall_force > 0.0,
            wall_force=wall_force,
            inside=inside,
            outside_below_rim=radial >= vial.inner_radius and tip_z < vial.height,
            vial_displacement=math.dist(pos, self._vial_home),
            vial_tilt=math.acos(max(-1.0, min(1.0, axis_z))),
            powder_removed=removed,
        )
        return self.last_report

    def step_info(self) -> dict[str, Any]:
        """The goal-independent reward terms and the step's facts, for ``info`` (and HER's copy of it)."""
        report = self.last_report
        penalised = (report.inside and not report.wall_contact) or (
            self.spec.reward.outside_penalty and report.outside_below_rim
        )
        return {
            "r_contact": R_CONTACT if penalised else 0.0,
            "r_vial": R_VIAL if report.vial_displacement > self.spec.reward.vial_moved_threshold else 0.0,
            "wall_contact": report.wall_contact,
            "wall_force": report.wall_force,
            "inside": report.inside,
            "outside_below_rim": report.outside_below_rim,
            "vial_displacement": report.vial_displacement,
            "vial_tilt": report.vial_tilt,
            "powder_removed": report.powder_removed,
            "powder_remaining": self.powder.remaining_fraction(),
        }

    # -- goal-conditioned interface ----------------------------------------------------------
    def get_obs(self) -> np.ndarray:
        return np.empty(0)

    def get_achieved_goal(self) -> np.ndarray:
        return self.tool.get_tcp_position()

    def is_success(
        self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Mapping[str, Any] | None = None
    ) -> np.ndarray:
        """Within the goal tolerance while the blade touches the wall."""
        if isinstance(info, Mapping) and np.ndim(achieved_goal) == 1 and "wall_contact" in info:
            # One transition (every env step): plain floats.
            near = math.dist(achieved_goal, desired_goal) < self.spec.reward.distance_threshold
            return np.asarray(near and bool(info["wall_contact"]))
        distance = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        contact = _info_terms(info, "wall_contact", np.shape(distance)) if info is not None else False
        return np.asarray((distance < self.spec.reward.distance_threshold) & np.asarray(contact, dtype=bool))

    def compute_reward(
        self,
        achieved_goal: np.ndarray,
        desired_goal: np.ndarray,
        info: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
    ) -> np.ndarray:
        weights = self.spec.reward
        if weights.variant is RewardVariant.force_band:
            paper = self._paper_reward(achieved_goal, desired_goal, info)
            shape = np.shape(paper)
            force = _info_terms(info, "force", (*shape, 3))
            return np.asarray(paper + force_band_term(force, weights.force_band), dtype=np.float32)
        return self._paper_reward(achieved_goal, desired_goal, info)

    def _paper_reward(
        self,
        achieved_goal: np.ndarray,
        desired_goal: np.ndarray,
        info: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None,
    ) -> np.ndarray:
        """``R_goal + w0 * R_contact + w1 * R_vial``, float32, for one transition or a batch."""
        weights = self.spec.reward
        if isinstance(info, Mapping) and np.ndim(achieved_goal) == 1 and "r_contact" in info and "r_vial" in info:
            # One transition (every env step): plain floats, no batch machinery.
            d = math.dist(map(float, achieved_goal), map(float, desired_goal)) / weights.distance_unit
            return np.float32(-d + weights.w0 * info["r_contact"] + weights.w1 * info["r_vial"])  # type: ignore[return-value]
        delta = np.asarray(achieved_goal, dtype=np.float64) - np.asarray(desired_goal, dtype=np.float64)
        distance = np.linalg.norm(delta, axis=-1) / weights.distance_unit
        shape = np.shape(distance)
        r_contact = _info_terms(info, "r_contact", shape)
        r_vial = _info_terms(info, "r_vial", shape)
        return np.asarray(-distance + weights.w0 * r_contact + weights.w1 * r_vial, dtype=np.float32)


def _info_terms(info: Any, key: str, shape: tuple[int, ...]) -> np.ndarray:
    """One info field, for a single ``info`` dict or a batch (sequence or array of dicts, as HER passes)."""
    if info is None:
        raise ValueError(
            f"compute_reward needs the step's info ({key!r}); with HerReplayBuffer set copy_info_dict=True"
        )
    if isinstance(info, Mapping):
        if key not in info:
            raise ValueError(f"info has no {key!r}: pass the info returned by step() (HER: copy_info_dict=True)")
        return np.broadcast_to(np.asarray(info[key], dtype=np.float64), shape)
    try:
        values = np.array([item[key] for item in info], dtype=np.float64)
    except (KeyError, TypeError) as err:
        raise ValueError(f"info has no {key!r}: pass the infos returned by step() (HER: copy_info_dict=True)") from err
    return values.reshape(shape)
