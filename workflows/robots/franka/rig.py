"""A scraping rig for franky-sim: the vial in its rack, the scraper on the arm and its holder, in
franky-sim's MuJoCo scene, with the powder on the vial's wall kept from the simulator's contacts.

The rig runs as its own process (``scrapelab franka-sim``): franky-sim serves libfranka's protocol
on ``host`` (a driver connects with ``franky.Robot(host, realtime_config=RealtimeConfig.Ignore)``),
and the rig's side channel (``channel.py``) on ``host:side_port`` carries what libfranka cannot: the
powder map and the fault controls for tests.

What the rig adds to franky-sim, and why:

- The scene, built before the simulation starts: the vial as :class:`~workflows.envs.config.VialSpec`
  says (flat wall segments, a floor; a mocap body when it stands in its rack, so that the rig's
  turntable can turn it, a free body otherwise), a rack around it, the scraper on the hand (handle
  between the fingers, blade below, tip at ``scraper.length`` from the hand's TCP) and its holder.
- The external wrench: franky-sim reports ``O_F_ext_hat_K`` as zeros. The rig fills it with the
  contact wrench on the scraper from everything else (base frame, force on the tool), so that
  libfranka's estimate, a driver reading it and franky's ``Measure.FORCE_Z`` reactions see the
  contact as on the arm.
- The powder: :class:`~workflows.envs.powder.PowderMap`, swept as the pybullet task sweeps it, by
  the blade tip's path in the vial's frame while the blade presses on the wall with at least
  ``powder.contact_threshold``.
- A jam: a weld of the scraper to the world, so that no motion moves it (``jam``/``unjam``).

The tool (``RigSpec.tool``): ``flange`` bolts the scraper to the hand (a child body of it, as in
``tool_mount: flange``); ``gripper`` stands it, a free body, in its holder at ``holder_position``
(the blade tip's place, tool pointing down), for ``tool_mount: gripper`` runs that take it with the
Franka Hand over franky-sim's gripper protocol (``franky.Gripper``). The holder is physical: a floor
the tip rests on and two bores (round the blade and, higher, round the handle) that keep it upright.

The grasp model (``gripper``): the fingers are franky-sim's, physical slide joints that a
``Gripper.move``/``grasp`` drives (its PD on the finger joints, capped at the command's force), and
they really close on the handle: the gripper's measured width stops at the handle's diameter and
franky's ``grasp`` succeeds or fails on that width. franky-sim's finger PD, though, targets the
commanded width itself, so fingers stopped on a handle of that width squeeze it with next to no
force, and two soft pads with point contacts would let a 16 cm lever slip under scraping loads. So
while the fingers hold the handle (closing: the commanded width at most the handle's diameter plus
1 mm; closed on it: the measured width within 1.5 mm of it; the handle's axis between the pads), the
rig welds the scraper to the hand, a rigid grip, centred and aligned between the pads as a
parallel gripper's V-grooved fingers hold a round handle; commanding the fingers open
(``Gripper.move`` wider) releases the weld and the scraper is a free body again, which gravity
settles in the holder. The ``tool`` request reports the scraper's pose and whether it is held.
"""

from __future__ import annotations

import math
import signal
import threading
import xml.etree.ElementTree as ET
from collections.abc import Callable
from typing import Annotated, Any

import mujoco
import numpy as np
from franky_sim import SimulationServer
from franky_sim.mujoco_simulator import FrankaMujocoRobot, MujocoSimulator
from pydantic import BaseModel, ConfigDict, Field

from workflows.envs.config import PowderSpec, ScraperSpec, VialSpec
from workflows.envs.powder import PowderMap
from workflows.robots.franka.channel import serve_channel
from workflows.robots.franka.config import HOME_JOINTS, Coordinate, ToolMount

HAND_TCP = 0.1034  # m: the Franka Hand's TCP along the hand's z axis (franky-sim's, libfranka's default)
_POWDER_EVERY = 5  # physics ticks (1 ms) between powder sweeps: a 2.5 mm step is swept in 8 pieces
_MIN_COLLISION_WALL = 0.004  # m: collision walls thicker than the glass, outwards (no tunnelling)
_WALL_NORMAL_MAX_Z = 0.7
# Glass is stiff: MuJoCo's default contact (20 ms time constant) lets a pressed blade sink millimetres
# into it; 2 ms, the shortest the 1 ms step resolves, keeps it near the pybullet scene's stiffness.
# franky-sim's joint gains are heavily overdamped (kv/kp = 0.1 s: the arm lags its command by ~100 ms,
# a 25 Hz step reaches a third of its target); about critically damped, it tracks within a step, as
# the real arm's joint controller and the pybullet servo of the simulation do.
_JOINT_DAMPING = (150.0, 150.0, 120.0, 120.0, 45.0, 45.0, 45.0)
_GLASS = {"solref": "0.002 1", "solimp": "0.95 0.99 0.0005"}
_GRIP_CLOSING = 0.001  # m: a commanded width at most the handle's diameter plus this closes on it
_GRIP_ON_HANDLE = 0.0015  # m: measured width within this of the handle's diameter: the fingers are on it
_PAD_REACH = 0.009  # m: the handle's axis within this of the pads' centre (hand x and z): between them


class RigSpec(BaseModel):
    """What the rig builds and where it listens."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    host: Annotated[str, Field(min_length=1, description="Loopback address franky-sim binds libfranka's ports on.")] = (
        "127.0.0.1"
    )
    side_port: Annotated[int, Field(ge=1, le=65535, description="TCP port of the side channel.")] = 21337
    vial: VialSpec = VialSpec()
    scraper: ScraperSpec = ScraperSpec()
    powder: PowderSpec = PowderSpec()
    vial_floor_centre: tuple[Coordinate, Coordinate, Coordinate] = (0.5, 0.0, 0.0015)
    vial_yaw: float = math.pi / 2
    holder_position: tuple[Coordinate, Coordinate, Coordinate] = (0.45, -0.25, 0.12)
    tool: Annotated[
        ToolMount,
        Field(description="flange: the scraper bolted to the hand; gripper: a free body standing in its holder."),
    ] = ToolMount.flange
    home_joints: tuple[float, float, float, float, float, float, float] = HOME_JOINTS
    realtime: Annotated[
        float, Field(ge=0.0, le=10.0, description="Speed cap as a multiple of real time (0: as fast as it can).")
    ] = 1.0


def _fmt(values: Any) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


class _SensingRobot(FrankaMujocoRobot):
    """franky-sim's FR3 whose state carries the rig's contact wrench as libfranka's external wrench,
    and the measured end-effector pose.

    .. warning:: franky-sim 1.0.4 reports the *desired* pose as ``O_T_EE`` (its forward kinematics
       returns pinocchio's frame by reference, which the desired pose's overwrites), so a blade held
       back by the glass would read as where it was sent. The rig recomputes it from the measured joints.
    """

    wrench = np.zeros(6)

    @property
    def state(self) -> Any:
        state = super().state
        wrench = tuple(float(w) for w in self.wrench)
        measured = self.to_franka_pose(self.kinematics(np.asarray(state.q)).copy())
        return state.replace(O_F_ext_hat_K=wrench, K_F_ext_hat_K=wrench, O_T_EE=measured)


class ScrapingRig:
    """The scene, the powder bookkeeping and the side channel around one franky-sim robot."""

    def __init__(self, spec: RigSpec) -> None:
        self.spec = spec
        self.powder = PowderMap(spec.powder)
        self._lock = threading.Lock()
        self._removed_since_probe = 0.0
        self._wall_force = 0.0
        self._pending: list[tuple[str, float]] = []
        self._ticks = 0
        self._prev_tip_z: float | None = None
        self._half_angle = math.asin(min(1.0, spec.scraper.blade_width / 2 / spec.vial.inner_radius))
        self.rotation = 0.0
        self.on_ready: Callable[[], None] = lambda: None  # called once both servers listen
        self.sim = MujocoSimulator()
        self.sim.init()
        self.robot = self.sim.add_robot(initial_q=spec.home_joints, initial_hand_width=0.04, kv=_JOINT_DAMPING)
        # franky-sim's add_robot builds its own class; the rig's only adds the external wrench to the state.
        self.robot.__class__ = _SensingRobot
        self.robot.wrench = np.zeros(6)
        self._build_scene()

    # -- the scene -----------------------------------------------------------------------------
    def _build_scene(self) -> None:
        spec = self.spec
        hand = next(b for b in self.sim.worldbody.iter("body") if b.get("name") == "robot0_hand")
        s = spec.scraper
        handle_top, blade_top, tip = HAND_TCP - 0.03, HAND_TCP + s.length - s.blade_length, HAND_TCP + s.length
        if spec.tool is ToolMount.gripper:
            # Standing in its holder, tool down (its frame is the hand's when held: z down, y reversed).
            standing = np.asarray(spec.holder_position) + np.array([0.0, 0.0, tip + 0.0005])
            scraper = ET.SubElement(self.sim.worldbody, "body", name="scraper", pos=_fmt(standing), quat="0 1 0 0")
            ET.SubElement(scraper, "freejoint", name="scraper_free")
        else:
            scraper = ET.SubElement(hand, "body", name="scraper", pos="0 0 0")
        ET.SubElement(
            scraper,
            "geom",
            name="scraper_handle",
            type="cylinder",
            size=_fmt([s.handle_radius, (blade_top - handle_top) / 2]),
            pos=_fmt([0, 0, (blade_top + handle_top) / 2]),
            mass=f"{s.mass * 0.7:.6g}",
            rgba="0.2 0.3 0.8 1",
        )
        # The blade's flat faces are normal to the hand's y axis (the fingers' axis): with the tool down
        # at yaw 0 it faces the base's +y, the wall in front of it, as in the pybullet simulation.
        blade = ET.SubElement(
            scraper,
            "geom",
            name="scraper_blade",
            type="box",
            size=_fmt([s.blade_width / 2, s.blade_thickness / 2, s.blade_length / 2]),
            pos=_fmt([0, 0, (blade_top + tip) / 2]),
            mass=f"{s.mass * 0.3:.6g}",
            friction="0.4 0.005 0.0001",
            rgba="0.8 0.8 0.85 1",
        )
        blade.attrib.update(_GLASS)
        ET.SubElement(scraper, "site", name="blade_tip", pos=_fmt([0, 0, tip]), size="0.001")

        v = spec.vial
        centre = np.asarray(spec.vial_floor_centre)
        vial = ET.SubElement(
            self.sim.worldbody,
            "body",
            name="vial",
            pos=_fmt(centre),
            euler=_fmt([0, 0, spec.vial_yaw]),
        )
        if v.in_rack:
            vial.set("mocap", "true")  # held by the rack, turned only by the rig's turntable
        else:
            ET.SubElement(vial, "freejoint", name="vial_free")
        n, r, h = v.segments, v.inner_radius, v.height
        wall = max(v.wall_thickness, _MIN_COLLISION_WALL)
        half_chord = (r + wall) * math.tan(math.pi / n) * 1.05
        per_part = v.mass / (n + 1)
        for k in range(n):
            phi = 2 * math.pi * k / n
            wall_geom = ET.SubElement(
                vial,
                "geom",
                name=f"vial_wall_{k}",
                type="box",
                size=_fmt([wall / 2, half_chord, h / 2]),
                pos=_fmt([(r + wall / 2) * math.cos(phi), (r + wall / 2) * math.sin(phi), h / 2]),
                euler=_fmt([0, 0, phi]),
                friction=f"{v.friction:.6g} 0.001 0.0001",
                mass=f"{per_part:.6g}",
                rgba="0.75 0.88 0.95 0.35",
            )
            wall_geom.attrib.update(_GLASS)
        ET.SubElement(
            vial,
            "geom",
            name="vial_floor",
            type="box",
            size=_fmt([(r + wall) * 0.8, (r + wall) * 0.8, v.floor_thickness / 2]),
            pos=_fmt([0, 0, -v.floor_thickness / 2]),
            friction=f"{v.friction:.6g} 0.001 0.0001",
            mass=f"{per_part:.6g}",
            rgba="0.75 0.88 0.95 0.35",
        )
        if v.in_rack:  # the rack: a block with a bore, drawn only (the mocap vial cannot move anyway)
            rack = ET.SubElement(self.sim.worldbody, "body", name="rack", pos=_fmt(centre - [0, 0, v.floor_thickness]))
            outer = r + wall + 0.004
            for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                ET.SubElement(
                    rack,
                    "geom",
                    type="box",
                    size=_fmt([0.004 if dx else outer + 0.008, 0.004 if dy else outer + 0.008, h * 0.25]),
                    pos=_fmt([dx * (outer + 0.004), dy * (outer + 0.004), h * 0.25]),
                    contype="0",
                    conaffinity="0",
                    rgba="0.35 0.35 0.4 1",
                )
        holder = ET.SubElement(self.sim.worldbody, "body", name="scraper_holder", pos=_fmt(spec.holder_position))
        if spec.tool is ToolMount.gripper:
            self._build_holder(holder)
        ET.SubElement(
            holder,
            "geom",
            type="cylinder",
            size=_fmt([0.015, spec.holder_position[2] / 2]),
            pos=_fmt([0, 0, -spec.holder_position[2] / 2 - 0.002]),
            contype="0",
            conaffinity="0",
            rgba="0.3 0.5 0.3 1",
        )
        equality = self.sim.scene.find("equality")
        assert equality is not None
        ET.SubElement(equality, "weld", name="jam", body1="scraper", active="false", solref="0.002 1")
        ET.SubElement(equality, "weld", name="grip", body1="scraper", body2="robot0_hand", active="false")

    def _build_holder(self, holder: ET.Element) -> None:
        """The holder's collision geometry (its body's origin is the blade tip's place): a floor the tip
        stands on, a bore round the blade and one round the handle's lower end, 8 walls each."""
        s = self.spec.scraper
        ET.SubElement(holder, "geom", name="holder_floor", type="box", size="0.012 0.012 0.003", pos="0 0 -0.003")
        handle_low = s.blade_length  # the handle's lower end above the tip
        bores = (
            (math.hypot(s.blade_width, s.blade_thickness) / 2 + 0.002, 0.0, 0.03),
            (s.handle_radius + 0.002, handle_low + 0.005, handle_low + 0.03),
        )
        for k, (radius, low, high) in enumerate(bores):
            thick = 0.003
            half_chord = (radius + thick) * math.tan(math.pi / 8) * 1.1
            for j in range(8):
                phi = 2 * math.pi * j / 8
                ET.SubElement(
                    holder,
                    "geom",
                    name=f"holder_bore{k}_{j}",
                    type="box",
                    size=_fmt([thick / 2, half_chord, (high - low) / 2]),
                    pos=_fmt(
                        [(radius + thick / 2) * math.cos(phi), (radius + thick / 2) * math.sin(phi), (low + high) / 2]
                    ),
                    euler=_fmt([0, 0, phi]),
                    rgba="0.3 0.5 0.3 0.5",
                )

    # -- running ----------------------------------------------------------------------------------
    def start(self) -> SimulationServer:
        server = SimulationServer(self.sim, hostname_candidates=[self.spec.host])
        server.init()
        model, data = self.sim.model, self.sim.data
        assert model is not None and data is not None
        self.model, self.data = model, data
        name = mujoco.mjtObj
        self._scraper_body = mujoco.mj_name2id(model, name.mjOBJ_BODY, "scraper")
        self._blade_geom = mujoco.mj_name2id(model, name.mjOBJ_GEOM, "scraper_blade")
        self._tip_site = mujoco.mj_name2id(model, name.mjOBJ_SITE, "blade_tip")
        self._vial_body = mujoco.mj_name2id(model, name.mjOBJ_BODY, "vial")
        self._flange_body = mujoco.mj_name2id(model, name.mjOBJ_BODY, "robot0_fr3_link7")
        self._jam = mujoco.mj_name2id(model, name.mjOBJ_EQUALITY, "jam")
        self._grip = mujoco.mj_name2id(model, name.mjOBJ_EQUALITY, "grip")
        self._hand_body = mujoco.mj_name2id(model, name.mjOBJ_BODY, "robot0_hand")
        self._handle_geom = mujoco.mj_name2id(model, name.mjOBJ_GEOM, "scraper_handle")
        names = {g: mujoco.mj_id2name(model, name.mjOBJ_GEOM, g) or "" for g in range(model.ngeom)}
        self._wall_geoms = frozenset(g for g, geom in names.items() if geom.startswith("vial_wall"))
        robot_root = mujoco.mj_name2id(model, name.mjOBJ_BODY, "robot0_fr3_link0")
        self._robot_bodies = frozenset(
            b for b in range(model.nbody) if self._descends(b, robot_root) or b == self._scraper_body
        )
        self.sim.register_pre_step_callback(lambda _sim: self._apply_pending())
        self.sim.register_post_step_callback(lambda _sim: self._after_step())
        self._channel = serve_channel(self.spec.host, self.spec.side_port, self.handle)
        return server

    def _descends(self, body: int, root: int) -> bool:
        while body > 0:
            if body == root:
                return True
            body = int(self.model.body_parentid[body])
        return False

    def run(self) -> None:
        """Serve until SIGTERM or SIGINT."""
        server = self.start()
        stop = threading.Event()

        def _stop(signum: int, frame: Any) -> None:
            stop.set()
            server.running = False

        signal.signal(signal.SIGTERM, _stop)
        signal.signal(signal.SIGINT, _stop)
        self.on_ready()
        try:
            server.running = True
            while server.running and not stop.is_set():
                server.run_once(realtime=self.spec.realtime if self.spec.realtime > 0 else False)
        finally:
            self._channel.shutdown()
            server.cleanup()

    # -- each physics tick (the simulation thread) --------------------------------------------------
    def _apply_pending(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, []
        for command, value in pending:
            if command == "jam":
                self._weld_scraper()
            elif command == "unjam":
                self.data.eq_active[self._jam] = 0
            elif command == "rotate":
                quat = np.zeros(4)
                mujoco.mju_axisAngle2Quat(quat, np.array([0.0, 0.0, 1.0]), self.spec.vial_yaw + value)
                self.data.mocap_quat[0] = quat

    def _weld_scraper(self) -> None:
        """Weld the scraper to the world where it is now: no motion of the arm moves it."""
        data = self.data
        eq = self.model.eq_data[self._jam]
        # MuJoCo's weld: body1's point ``eq[3:6]`` (its frame) onto the anchor ``eq[:3]`` (body2's frame,
        # here the world's), and body1's orientation times ``eq[6:10]`` onto body2's (the world's).
        eq[:3] = data.xpos[self._scraper_body]
        eq[3:6] = 0.0
        quat = np.zeros(4)
        mujoco.mju_negQuat(quat, data.xquat[self._scraper_body])
        eq[6:10] = quat
        eq[10] = 1.0
        data.eq_active[self._jam] = 1

    def _after_step(self) -> None:
        data = self.data
        force = np.zeros(3)
        torque = np.zeros(3)
        wall_force = 0.0
        tip = data.site_xpos[self._tip_site]
        flange = data.xpos[self._flange_body]
        f6 = np.zeros(6)
        for i in range(data.ncon):
            contact = data.contact[i]
            b1, b2 = self.model.geom_bodyid[contact.geom1], self.model.geom_bodyid[contact.geom2]
            mine1, mine2 = b1 == self._scraper_body, b2 == self._scraper_body
            if mine1 == mine2 or (b1 if mine2 else b2) in self._robot_bodies:
                continue
            mujoco.mj_contactForce(self.model, data, i, f6)
            frame = contact.frame.reshape(3, 3)
            on_geom2 = frame.T @ f6[:3]  # MuJoCo's contact force acts on geom2 (normal from geom1 to geom2)
            on_tool = on_geom2 if mine2 else -on_geom2
            force += on_tool
            torque += np.cross(contact.pos - flange, on_tool)
            other = contact.geom1 if mine2 else contact.geom2
            blade = contact.geom2 if mine2 else contact.geom1
            if blade == self._blade_geom and other in self._wall_geoms and abs(frame[0, 2]) < _WALL_NORMAL_MAX_Z:
                wall_force += float(f6[0])
        self.robot.wrench = np.concatenate([force, torque])
        if self.spec.tool is ToolMount.gripper:
            self._update_grip()
        self._wall_force = wall_force
        self._ticks += 1
        if self._ticks % _POWDER_EVERY == 0:
            self._sweep(tip.copy(), wall_force)

    # -- the grasp model (tool: gripper) -------------------------------------------------------------
    def _handle_between_pads(self) -> bool:
        """The handle's axis passes between the fingers' pads (hand frame: near the TCP in x and z)."""
        data = self.data
        hand_rot = data.xmat[self._hand_body].reshape(3, 3)
        centre = data.geom_xpos[self._handle_geom]
        axis = data.geom_xmat[self._handle_geom].reshape(3, 3)[:, 2]
        tcp = data.xpos[self._hand_body] + hand_rot[:, 2] * HAND_TCP
        # The handle's axis point closest to the pads' centre, in the hand's frame.
        along = float(np.dot(tcp - centre, axis))
        half = float(self.model.geom_size[self._handle_geom][1])
        point = centre + axis * max(-half, min(half, along))
        local = hand_rot.T @ (point - tcp)
        return abs(float(local[0])) < _PAD_REACH and abs(float(local[2])) < _PAD_REACH

    def holding(self) -> bool:
        """Whether the scraper is in the hand: always with the flange mount; the grip weld's state else."""
        if self.spec.tool is ToolMount.flange:
            return True
        return bool(self.data.eq_active[self._grip])

    def _update_grip(self) -> None:
        diameter = 2 * self.spec.scraper.handle_radius
        commanded = self.robot._hand_goal_width  # franky-sim's finger target: what the last move/grasp asked
        closing = commanded <= diameter + _GRIP_CLOSING
        if self.data.eq_active[self._grip]:
            if not closing:  # the fingers open: let go
                self.data.eq_active[self._grip] = 0
            return
        if closing and abs(self.robot.hand_width - diameter) < _GRIP_ON_HANDLE and self._handle_between_pads():
            self._weld_to_hand()

    def _weld_to_hand(self) -> None:
        """Weld the scraper to the hand as a parallel gripper's V-grooved fingers hold it: the handle
        centred between the pads and aligned with the hand (the scraper's frame is then the hand's,
        as a bolted one's), at the height along the handle where the fingers met it. A scraper that
        stood a millimetre or two off in its holder's bores is pulled straight as the fingers close,
        so the blade tip is where the controller's tool offset says, and goes back into the bores."""
        data = self.data
        eq = self.model.eq_data[self._grip]
        hand_rot = data.xmat[self._hand_body].reshape(3, 3)
        along = float((hand_rot.T @ (data.xpos[self._scraper_body] - data.xpos[self._hand_body]))[2])
        eq[:3] = (0.0, 0.0, along)  # the scraper's origin, in the hand's frame
        eq[3:6] = 0.0
        eq[6:10] = (1.0, 0.0, 0.0, 0.0)  # the scraper's orientation is the hand's
        eq[10] = 1.0
        data.eq_active[self._grip] = 1

    def tool_state(self) -> dict[str, Any]:
        data = self.data
        hand_rot = data.xmat[self._hand_body].reshape(3, 3)
        return {
            "position": data.xpos[self._scraper_body].tolist(),
            "tip": data.site_xpos[self._tip_site].tolist(),
            "tcp": (data.xpos[self._hand_body] + hand_rot[:, 2] * HAND_TCP).tolist(),
            "held": self.holding(),
            "width": float(self.robot.hand_width),
            "holder": list(self.spec.holder_position),
        }

    def vial_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The vial's inner floor centre and rotation (world = base frame)."""
        body = self._vial_body
        return self.data.xpos[body].copy(), self.data.xmat[body].reshape(3, 3).copy()

    def _sweep(self, tip: np.ndarray, wall_force: float) -> None:
        origin, rotation = self.vial_frame()
        local = rotation.T @ (tip - origin)
        z = float(local[2])
        prev, self._prev_tip_z = self._prev_tip_z, z
        if prev is None or wall_force < self.spec.powder.contact_threshold:
            return
        angle = math.atan2(float(local[1]), float(local[0]))
        with self._lock:
            self._removed_since_probe += self.powder.sweep(angle, self._half_angle, prev, z)

    def tilt(self) -> float:
        _, rotation = self.vial_frame()
        return math.acos(max(-1.0, min(1.0, float(rotation[2, 2]))))

    # -- the side channel (its own threads) -------------------------------------------------------------
    def handle(self, request: dict[str, Any]) -> dict[str, Any]:
        cmd = request.get("cmd")
        if cmd == "hello":
            return {"sectors": self.spec.powder.sectors, "bands": self.spec.powder.bands}
        if cmd == "powder":
            with self._lock:
                return {"cells": self.powder.cells.tolist(), "initial": self.powder.initial.tolist()}
        if cmd == "probe":
            with self._lock:
                removed, self._removed_since_probe = self._removed_since_probe, 0.0
            tip = self.data.site_xpos[self._tip_site].tolist()
            return {"removed": removed, "tilt": self.tilt(), "wall_force": self._wall_force, "tip": tip}
        if cmd == "tool":
            return self.tool_state()
        if cmd == "wrench":
            wrench = self.robot.wrench
            return {"force": wrench[:3].tolist(), "torque": wrench[3:].tolist()}
        if cmd in ("jam", "unjam"):
            with self._lock:
                self._pending.append((cmd, 0.0))
            return {"ok": True}
        if cmd == "rotate":
            if not self.spec.vial.in_rack:
                raise ValueError("the rig's turntable needs the vial in its rack")
            self.rotation = (self.rotation + float(request["angle"])) % (2 * math.pi)
            with self._lock:
                self._pending.append(("rotate", self.rotation))
            return {"rotation": self.rotation}
        raise ValueError(f"unknown command {cmd!r}")
