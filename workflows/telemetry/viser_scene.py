"""The scraping scene in a viser server: the Panda's meshes (ViserUrdf), the scraper, the vial with
its powder map as colours, the goal, the force on the tool as an arrow and the TCP's trail.

Everything is added to the server's scene, which viser broadcasts: every browser that connects sees
the same scene, late ones included.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import trimesh
import viser
import yourdfpy
from viser.extras import ViserUrdf

from workflows.envs.scraper_urdf import PANDA_URDF
from workflows.telemetry.scene import (
    ARM_JOINT_NAMES,
    GLASS_RGBA,
    ROBOT_BASE,
    ScrapeScene,
    powder_colours,
    quaternion_product,
)
from workflows.telemetry.trajectory import Frame

FORCE_ARROW_M_PER_N = 0.002  # as in the Rerun recording: 10 N draws as 2 cm
logger = logging.getLogger(__name__)
_TRAIL_RGB = (255, 128, 0)
_FORCE_RGB = (220, 40, 40)
_GOAL_RGB = (30, 170, 60)


def panda_mesh_filename(fname: str) -> str:
    """yourdfpy filename handler: ``package://`` paths of pybullet_data's franka_panda/panda.urdf
    resolve in that package; absolute paths (the env's generated URDF) stay as they are."""
    if fname.startswith("package://"):
        return str(PANDA_URDF.parent / fname.removeprefix("package://"))
    return fname


def load_robot(urdf: Path) -> yourdfpy.URDF:
    robot = yourdfpy.URDF.load(
        str(urdf),
        build_collision_scene_graph=False,
        load_collision_meshes=False,
        filename_handler=panda_mesh_filename,
    )
    for mesh in robot.scene.geometry.values():
        # The Panda's OBJ parts are textured from one palette image (colors.png), which the browser
        # drew as nearly invisible: give each part its material's plain colour (white or dark grey).
        material = getattr(mesh.visual, "material", None)
        if isinstance(mesh, trimesh.Trimesh) and material is not None:
            colour = getattr(material, "main_color", None)
            if colour is not None:
                mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=np.asarray(colour, dtype=np.uint8))
    return robot


def _wxyz_about_z(angle: float) -> tuple[float, float, float, float]:
    return (math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2))


class _ArmJoints:
    """Turns the arm's seven joint frames of a :class:`ViserUrdf` directly.

    ``ViserUrdf.update_cfg`` recomputes every joint through trimesh's scene graph (about 3 ms for
    the Panda with its tool, on the worker that shares the interpreter with the run); the arm's
    joints are revolute, so each frame only turns about its axis from its fixed origin. Reads the
    frames ViserUrdf made (``_joint_frames``, in ``joint_map`` order: viser 1.1's layout).
    """

    def __init__(self, robot: ViserUrdf, names: tuple[str, ...]) -> None:
        urdf = robot._urdf
        frames = dict(zip([joint.name for joint in urdf.joint_map.values()], robot._joint_frames, strict=False))
        self.frames = [frames[name] for name in names]
        joints = [urdf.joint_map[name] for name in names]
        if any(joint.type not in ("revolute", "continuous") for joint in joints):
            raise ValueError("the arm joints must be revolute")
        origins = [joint.origin if joint.origin is not None else np.eye(4) for joint in joints]
        self.origin_wxyz = np.array([viser.transforms.SO3.from_matrix(o[:3, :3]).wxyz for o in origins])
        self.axes = np.array([np.asarray(joint.axis, dtype=np.float64) for joint in joints])

    def set(self, angles: np.ndarray) -> None:
        half = np.asarray(angles, dtype=np.float64)[:, None] / 2
        turns = np.hstack([np.cos(half), self.axes * np.sin(half)])
        for frame, q in zip(self.frames, quaternion_product(self.origin_wxyz, turns), strict=True):
            frame.wxyz = q


class ViserScene:
    """Adds the scene to ``server`` once; :meth:`show` moves it to a :class:`Frame`."""

    def __init__(self, server: viser.ViserServer, scene: ScrapeScene) -> None:
        self.server = server
        self.scene = scene
        api = server.scene
        api.set_up_direction("+z")
        # Browsers open on the arm and the vial in front of it (each may then move its own camera).
        server.initial_camera.position = (0.45, -0.55, 0.4)
        server.initial_camera.look_at = (-0.15, 0.0, 0.12)
        api.add_grid("/floor", width=1.2, height=0.8, cell_size=0.05, section_size=0.25, position=(-0.3, 0.0, 0.0))
        api.add_frame("/robot", show_axes=False, position=tuple(ROBOT_BASE))
        self.robot = ViserUrdf(server, load_robot(scene.urdf), root_node_name="/robot")
        names = self.robot.get_actuated_joint_names()
        self._arm = np.array([names.index(n) for n in ARM_JOINT_NAMES])
        self._cfg = np.zeros(len(names))
        for i, name in enumerate(names):
            if "finger" in name:
                self._cfg[i] = scene.finger_opening  # closed on the handle, as in the simulation
        self.robot.update_cfg(self._cfg)
        try:
            self._arm_joints: _ArmJoints | None = _ArmJoints(self.robot, ARM_JOINT_NAMES)
        except (AttributeError, KeyError, ValueError) as err:  # another viser layout: the slow, general path
            logger.warning("arm joints updated through ViserUrdf.update_cfg (%s)", err)
            self._arm_joints = None
        self.vial = api.add_frame(
            "/vial", show_axes=False, position=tuple(scene.vial_origin), wxyz=_wxyz_about_z(scene.vial_yaw(0.0))
        )
        vertices, faces = scene.glass_mesh()
        api.add_mesh_simple(
            "/vial/glass", vertices, faces, color=GLASS_RGBA[:3], opacity=0.3, side="double", cast_shadow=False
        )
        self._powder_cells = scene.initial_powder()
        self.powder = api.add_point_cloud(
            "/vial/powder",
            points=scene.powder_centres().astype(np.float32),
            colors=powder_colours(self._powder_cells),
            point_size=scene.powder_cell_size() * 0.9,
            point_shape="rounded",
            precision="float32",
        )
        centre, half = scene.goal_zone()
        api.add_box("/goal_zone", color=_GOAL_RGB, dimensions=tuple(2 * half), opacity=0.3, position=tuple(centre))
        self.goal = api.add_icosphere("/goal", radius=0.0012, color=_GOAL_RGB, visible=False)
        self.trail = api.add_line_segments(
            "/tcp_trail", points=np.zeros((1, 2, 3), dtype=np.float32), colors=_TRAIL_RGB, thickness=0.0006
        )
        self.force = api.add_arrows(
            "/force",
            points=np.zeros((1, 2, 3), dtype=np.float32),
            colors=_FORCE_RGB,
            shaft_radius=0.0005,
            head_radius=0.0012,
            head_length=0.003,
            visible=False,
        )
        self.status = server.gui.add_markdown("**waiting for the run**")
        self.shown: Frame | None = None

    def show(self, frame: Frame) -> None:
        previous = self.shown
        with self.server.atomic():
            if previous is None or not np.array_equal(previous.joints, frame.joints):
                if self._arm_joints is not None:
                    self._arm_joints.set(frame.joints)
                else:
                    self._cfg[self._arm] = frame.joints
                    self.robot.update_cfg(self._cfg)
            if previous is None or previous.vial_rotation != frame.vial_rotation:
                self.vial.wxyz = _wxyz_about_z(self.scene.vial_yaw(frame.vial_rotation))
            if frame.powder is not self._powder_cells:
                self._powder_cells = frame.powder
                self.powder.colors = powder_colours(frame.powder)
            trail = frame.trail if len(frame.trail) > 1 else np.vstack([frame.tcp, frame.tcp])
            self.trail.points = np.stack([trail[:-1], trail[1:]], axis=1).astype(np.float32)
            magnitude = float(np.linalg.norm(frame.force))
            self.force.visible = magnitude > 1e-3
            if magnitude > 1e-3:
                tip = frame.tcp + frame.force * FORCE_ARROW_M_PER_N
                self.force.points = np.array([[frame.tcp, tip]], dtype=np.float32)
            self.goal.visible = frame.goal is not None
            if frame.goal is not None:
                self.goal.position = tuple(frame.goal)
            limit = self.scene.force_limit_n
            self.status.content = (
                f"**{frame.status}**  \nstep {frame.step} · {frame.sim_time:.2f} s simulated  \n"
                f"|F| {magnitude:.1f} N{f' (limit {limit:.0f} N)' if limit is not None else ''}"
                f"{' · contact' if frame.contact else ''}"
            )
        self.shown = frame
