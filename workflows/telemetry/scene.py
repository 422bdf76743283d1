"""What a viewer draws of a scraping scene, from its description alone: robot model, vial, powder
cells, goal zone. Shared by the Rerun recording and the viser view, so both show the same thing.

:class:`ScrapeScene` is that description (the task's geometry, the force limit, the regions): small
and picklable, so a telemetry process gets it as it is; the caller builds it, from a scraping run's
parameters (:meth:`ScrapeScene.for_run`) or an environment's keyword arguments
(:meth:`ScrapeScene.for_env`). Telemetry knows nothing of the packages those come from.

Frames: the world frame of the simulation (metres, z up). The vial's frame has its origin at the
centre of the inner floor and turns with the vial: yaw ``VIAL_BASE_YAW + rotation`` about world z.
The powder map lives in the vial's frame (sector ``k`` at angle ``k * 2*pi / sectors`` from its +x).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from workflows.envs.config import PowderSpec, ScraperSpec, TaskSpec, VialSpec, task_spec
from workflows.envs.powder import PowderMap
from workflows.envs.scraper_urdf import panda_with_scraper_urdf
from workflows.envs.world import VIAL_BASE_YAW, floor_centre, wall_reach_y
from workflows.messages import EventKind, EventMessage, Message, TelemetryMessage

# Where PandaScraper puts the arm's base (its default ``base_position``, workflows/envs/panda.py).
ROBOT_BASE = np.array([-0.6, 0.0, 0.0])
ARM_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINT_NAMES = ("panda_finger_joint1", "panda_finger_joint2")

POWDER_RGB = np.array([236, 168, 52], dtype=np.float64)  # crystals
CLEAN_RGB = np.array([200, 225, 240], dtype=np.float64)  # bare glass
GLASS_RGBA = (190, 225, 243, 70)
_POWDER_INSET = 0.0003  # m inside the wall, so the cells show in front of the glass
_GOAL_OFF_WALL = 0.0003  # m: goals sit this far off the wall (workflows/envs/task.py)


class ScrapeSetup(Protocol):
    """What a scene is built from for a scraping run (a ``ScrapeParams`` is one)."""

    @property
    def vial(self) -> VialSpec: ...
    @property
    def scraper(self) -> ScraperSpec: ...
    @property
    def powder(self) -> PowderSpec: ...
    @property
    def force_limit_n(self) -> float: ...
    @property
    def regions(self) -> int: ...


@dataclass(frozen=True)
class ScrapeScene:
    """The scene a recording or a view draws. ``force_limit_n`` is drawn as a line beside the force
    (None: the run has none, as an evaluation's environment); ``regions`` is how many regions the
    run's wall is divided into."""

    spec: TaskSpec = field(default_factory=TaskSpec)
    force_limit_n: float | None = None
    regions: int = 1

    @classmethod
    def for_run(cls, run: ScrapeSetup) -> ScrapeScene:
        """The scene of a scraping run: its vial, scraper and powder, its force limit and regions."""
        spec = TaskSpec(vial=run.vial, scraper=run.scraper, powder=run.powder)
        return cls(spec, run.force_limit_n, run.regions)

    @classmethod
    def for_env(cls, env_kwargs: Mapping[str, Any], force_limit_n: float | None = None) -> ScrapeScene:
        """The scene of an environment made with these keyword arguments (an evaluation's, a
        training run's): those of a :class:`TaskSpec` count, the others are not the scene's."""
        return cls(task_spec(**{k: v for k, v in env_kwargs.items() if k in TaskSpec.model_fields}), force_limit_n)

    @functools.cached_property
    def urdf(self) -> Path:
        """The arm with this scene's scraper (written once per scraper geometry, where it is drawn)."""
        return panda_with_scraper_urdf(self.spec.scraper)

    # -- the vial ---------------------------------------------------------------------------------
    @property
    def vial_origin(self) -> np.ndarray:
        return floor_centre(self.spec.vial)

    @staticmethod
    def vial_yaw(rotation: float) -> float:
        return VIAL_BASE_YAW + rotation

    def vial_quaternion_xyzw(self, rotation: float) -> np.ndarray:
        half = self.vial_yaw(rotation) / 2
        return np.array([0.0, 0.0, math.sin(half), math.cos(half)])

    def glass_mesh(self, segments: int = 48) -> tuple[np.ndarray, np.ndarray]:
        """An open tube with a floor (vertices, triangles), in the vial's frame."""
        vial = self.spec.vial
        angles = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
        ring = np.stack([np.cos(angles), np.sin(angles)], axis=1) * vial.inner_radius
        bottom = np.column_stack([ring, np.zeros(segments)])
        top = np.column_stack([ring, np.full(segments, vial.height)])
        vertices = np.vstack([bottom, top, [[0.0, 0.0, 0.0]]])
        i = np.arange(segments)
        j = (i + 1) % segments
        wall = np.concatenate([np.column_stack([i, j, j + segments]), np.column_stack([i, j + segments, i + segments])])
        floor = np.column_stack([np.full(segments, 2 * segments), j, i])
        return vertices, np.vstack([wall, floor]).astype(np.uint32)

    # -- the powder -------------------------------------------------------------------------------
    def initial_powder(self) -> np.ndarray:
        return PowderMap(self.spec.powder).initial

    def powder_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """One quad per cell on the inner wall (4 vertices each, sector-major as the map), vial frame."""
        powder = self.spec.powder
        width = 2 * math.pi / powder.sectors
        radius = self.spec.vial.inner_radius - _POWDER_INSET
        edges = np.linspace(powder.z_min, powder.z_max, powder.bands + 1)
        sector = np.repeat(np.arange(powder.sectors), powder.bands)
        band = np.tile(np.arange(powder.bands), powder.sectors)
        a0, a1 = (sector - 0.5) * width, (sector + 0.5) * width
        z0, z1 = edges[band], edges[band + 1]
        corners = [(a0, z0), (a1, z0), (a1, z1), (a0, z1)]
        vertices = np.stack(
            [np.column_stack([radius * np.cos(a), radius * np.sin(a), z]) for a, z in corners], axis=1
        ).reshape(-1, 3)
        base = 4 * np.arange(sector.size)[:, None]
        faces = np.concatenate([base + np.array([0, 1, 2]), base + np.array([0, 2, 3])]).astype(np.uint32)
        return vertices, faces

    def powder_centres(self) -> np.ndarray:
        """Centre of each cell on the inner wall, (sectors * bands, 3), vial frame."""
        vertices, _ = self.powder_mesh()
        return vertices.reshape(-1, 4, 3).mean(axis=1)

    def powder_cell_size(self) -> float:
        powder = self.spec.powder
        arc = 2 * math.pi * self.spec.vial.inner_radius / powder.sectors
        return float(min(arc, (powder.z_max - powder.z_min) / powder.bands))

    # -- the goal ---------------------------------------------------------------------------------
    def goal_zone(self) -> tuple[np.ndarray, np.ndarray]:
        """Centre and half sizes of the box the pass goals are drawn from (world frame; it faces the
        tool, whatever the vial's rotation): across the region in front of the tool, against the
        curved wall (nearer the axis at the sides), at the goal heights (``Scrape._sample_goal``)."""
        spec = self.spec
        half_x = spec.vial.inner_radius * math.sin(spec.region_angle / 2)
        near, far = wall_reach_y(spec, half_x) - _GOAL_OFF_WALL, wall_reach_y(spec, 0.0) - _GOAL_OFF_WALL
        lo, hi = spec.goal_height
        centre = self.vial_origin + np.array([0.0, (near + far) / 2, (lo + hi) / 2])
        return centre, np.array([half_x, max((far - near) / 2, 0.0005), max((hi - lo) / 2, 0.0005)])

    @property
    def finger_opening(self) -> float:
        return self.spec.scraper.handle_radius


def quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (w, x, y, z) quaternions; either side may be batched (..., 4)."""
    w1, x1, y1, z1 = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    w2, x2, y2, z2 = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def powder_colours(cells: Any) -> np.ndarray:
    """RGB (uint8) per cell, from bare glass (0) to a full coat of crystals (1), sector-major."""
    amount = np.clip(np.asarray(cells, dtype=np.float64).reshape(-1, 1), 0.0, 1.0)
    return np.round(CLEAN_RGB + amount * (POWDER_RGB - CLEAN_RGB)).astype(np.uint8)


class VialTracker:
    """The vial's rotation as a run's messages tell it (``vial_rotated`` events carry the turn,
    evaluation frames the rotation itself)."""

    def __init__(self) -> None:
        self.rotation = 0.0

    def update(self, msg: Message) -> bool:
        """True when this message turned the vial."""
        if isinstance(msg, EventMessage) and msg.kind is EventKind.vial_rotated and "angle_rad" in msg.data:
            self.rotation = (self.rotation + float(msg.data["angle_rad"])) % (2 * math.pi)
            return True
        if isinstance(msg, TelemetryMessage) and msg.vial_rotation is not None:
            changed = abs(msg.vial_rotation - self.rotation) > 1e-9
            self.rotation = msg.vial_rotation
            return changed
        return False
