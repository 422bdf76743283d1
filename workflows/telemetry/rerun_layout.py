"""The entity paths of a scraping recording and its default Rerun blueprint (what a viewer opens on)."""

from __future__ import annotations

import rerun.blueprint as rrb

# 3D, in the world frame (metres, z up).
WORLD = "/world"
ROBOT = "/world/panda"  # the URDF's geometry (UrdfTree with the prefix "world", robot named "panda")
ROBOT_BASE = "/world/robot_base"
JOINTS = "/world/panda/joints"  # one Transform3D per moving joint, per control step
TCP = "/world/tcp"
TCP_TRAIL = "/world/tcp_trail"
FORCE_ARROW = "/world/force"
VIAL = "/world/vial"
GLASS = "/world/vial/glass"
POWDER = "/world/vial/powder"
GOAL_ZONE = "/world/goal_zone"
GOAL = "/world/goal"

# Time series.
FORCE = "/force"  # one row per step: Fx, Fy, Fz, |F| and the |Fz| limit (a line), N
FORCE_SERIES = ("Fx", "Fy", "Fz", "|F|")
CONTACT = "/contact"
REWARD = "/reward"
REGION_PASS = "/run/region_pass"  # one row per step: region, pass (from 0)
PROGRESS = "/run/progress"
POWDER_RECOVERED = "/run/powder_recovered"

# Text logs.
STATE_LOG = "/log/state"
EVENT_LOG = "/log/events"

STEP = "step"  # control steps
SIM_TIME = "sim_time"  # simulated seconds


def default_blueprint() -> rrb.Blueprint:
    """The 3D scene beside the force on the tool, the run's progress and its log."""
    scene = rrb.Spatial3DView(
        name="Scene",
        origin=WORLD,
        eye_controls=rrb.EyeControls3D(position=(0.35, -0.35, 0.3), look_target=(0.0, 0.0, 0.04), eye_up=(0, 0, 1)),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            scene,
            rrb.Vertical(
                rrb.TimeSeriesView(name="Force on the tool (N)", origin=FORCE),
                rrb.TimeSeriesView(name="Progress", contents=[f"{PROGRESS}", f"{POWDER_RECOVERED}", CONTACT, REWARD]),
                rrb.TimeSeriesView(name="Region and pass", origin=REGION_PASS),
                rrb.TextLogView(name="Log", origin="/log"),
                row_shares=[3, 2, 1, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=SIM_TIME),
        collapse_panels=True,
    )
