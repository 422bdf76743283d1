"""The simulated world's numbers, without its physics engine: where the vial stands, how far the
blade reaches towards its wall, and the arm's constants the controllers share. The recorder, the
viewers, the replay and the real arm's driver read them; importing this module loads neither
pybullet nor panda-gym (``workflows/envs/task.py`` and ``panda.py`` build the simulation on it).
"""

from __future__ import annotations

import math

import numpy as np

from workflows.envs.config import TaskSpec, VialSpec

VIAL_POSITION = np.array([0.0, 0.0, 0.0])  # centre of the vial's footprint on the bench
# The vial's local +x axis faces the tool (world +y) when it has not been rotated.
VIAL_BASE_YAW = math.pi / 2
# Against glass the position-servoed arm presses with about this many newtons per unit of action
# into the wall (measured: 0.01 -> 1.6 N, 0.05 -> 9.6 N); controllers that regulate force use it.
NEWTONS_PER_ACTION = 160.0
FORCE_SCALE = 10.0  # N; observed force is tanh(F / FORCE_SCALE), inside the declared bounds [-1, 1]


def floor_centre(vial: VialSpec) -> np.ndarray:
    """The centre of the vial's inner floor when it stands upright at its place, world frame, m."""
    return VIAL_POSITION + np.array([0.0, 0.0, vial.floor_thickness])


def wall_reach_y(spec: TaskSpec, x: float, vial: VialSpec | None = None) -> float:
    """How far along +y (from the vial axis) the TCP can go at lateral offset ``x`` before the flat
    blade rests against the curved wall in front of it, m (``vial``: the episode's, default the spec's)."""
    vial = vial or spec.vial
    reach = vial.inner_radius * math.cos(math.pi / vial.segments)  # flat segments lie a bit inside
    corner = abs(x) + spec.scraper.blade_width / 2
    return math.sqrt(max(reach**2 - corner**2, 0.0)) - spec.scraper.blade_thickness / 2
