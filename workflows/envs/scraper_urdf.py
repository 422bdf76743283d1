"""The Panda of pybullet_data with a laboratory scraper rigidly fixed in its gripper, as one URDF.

A rigid fixed joint (rather than a pybullet constraint) keeps the tool exactly where the gripper
holds it, so the tool centre point is a link that inverse kinematics can target directly.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import pybullet_data

from workflows.envs.config import ScraperSpec

PANDA_URDF = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"

HANDLE_LINK = "scraper_handle"
BLADE_LINK = "scraper_blade"
TIP_LINK = "scraper_tip"

# The grasp point between the fingers, in the hand's frame (panda_grasptarget of the URDF).
_GRASP_OFFSET = 0.105
# How far the handle reaches above the grasp point, into the fingers.
_HANDLE_STUB = 0.02


def _box_inertia(mass: float, x: float, y: float, z: float) -> str:
    ixx, iyy, izz = (mass / 12 * (b * b + c * c) for b, c in ((y, z), (x, z), (x, y)))
    return f'<inertia ixx="{ixx:.3e}" ixy="0" ixz="0" iyy="{iyy:.3e}" iyz="0" izz="{izz:.3e}"/>'


def _scraper_links(spec: ScraperSpec) -> str:
    handle = spec.length - spec.blade_length
    handle_total = handle + _HANDLE_STUB
    blade_mass = spec.mass * 0.3
    handle_mass = spec.mass - blade_mass
    r = spec.handle_radius
    w, t, b = spec.blade_width, spec.blade_thickness, spec.blade_length
    return f"""
  <link name="{HANDLE_LINK}">
    <inertial>
      <origin xyz="0 0 {(handle - _HANDLE_STUB) / 2:.6f}"/><mass value="{handle_mass:.6f}"/>
      {_box_inertia(handle_mass, 2 * r, 2 * r, handle_total)}
    </inertial>
    <visual>
      <origin xyz="0 0 {(handle - _HANDLE_STUB) / 2:.6f}"/>
      <geometry><cylinder radius="{r:.6f}" length="{handle_total:.6f}"/></geometry>
      <material name="scraper_white"><color rgba="0.95 0.95 0.95 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 {(handle - _HANDLE_STUB) / 2:.6f}"/>
      <geometry><cylinder radius="{r:.6f}" length="{handle_total:.6f}"/></geometry>
    </collision>
  </link>
  <joint name="scraper_grasp" type="fixed">
    <parent link="panda_hand"/><child link="{HANDLE_LINK}"/>
    <origin rpy="0 0 0" xyz="0 0 {_GRASP_OFFSET}"/>
  </joint>
  <link name="{BLADE_LINK}">
    <inertial>
      <origin xyz="0 0 {b / 2:.6f}"/><mass value="{blade_mass:.6f}"/>
      {_box_inertia(blade_mass, w, t, b)}
    </inertial>
    <visual>
      <origin xyz="0 0 {b / 2:.6f}"/>
      <geometry><box size="{w:.6f} {t:.6f} {b:.6f}"/></geometry>
      <material name="scraper_steel"><color rgba="0.15 0.15 0.17 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 {b / 2:.6f}"/>
      <geometry><box size="{w:.6f} {t:.6f} {b:.6f}"/></geometry>
    </collision>
  </link>
  <joint name="scraper_blade_joint" type="fixed">
    <parent link="{HANDLE_LINK}"/><child link="{BLADE_LINK}"/>
    <origin rpy="0 0 0" xyz="0 0 {handle:.6f}"/>
  </joint>
  <link name="{TIP_LINK}">
    <inertial><mass value="0.0001"/><inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/></inertial>
  </link>
  <joint name="scraper_tcp" type="fixed">
    <parent link="{BLADE_LINK}"/><child link="{TIP_LINK}"/>
    <origin rpy="0 0 0" xyz="0 0 {b:.6f}"/>
  </joint>
"""


def panda_with_scraper_urdf(spec: ScraperSpec, cache_dir: Path | None = None) -> Path:
    """Write (once per scraper geometry) the combined URDF and return its path.

    Mesh paths of the Panda are made absolute, so the file can live outside pybullet_data.
    """
    text = PANDA_URDF.read_text()
    meshes = (PANDA_URDF.parent / "meshes").as_posix()
    text = text.replace("package://meshes/", meshes + "/")
    closing = text.rindex("</robot>")
    text = text[:closing] + _scraper_links(spec) + text[closing:]
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    directory = cache_dir or Path(tempfile.gettempdir()) / "scrapelab-urdf"
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"panda_scraper_{digest}.urdf"
    if not path.exists():
        # Written under a private name, then renamed: parallel workers never read a half-written file.
        fd, tmp = tempfile.mkstemp(dir=directory, suffix=".urdf.tmp")
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
        os.replace(tmp, path)
    return path
