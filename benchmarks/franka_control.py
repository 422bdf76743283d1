"""The Franka driver's control step against franky-sim: rate and jitter of the 40 ms period.

Starts a rig (``scrapelab franka-sim``) on a loopback address of its own, puts the blade at the
start pose inside the vial, then times, in the same run and on the same arm:

- **driver**: ``FrankaScrapingRobot.step`` (press cap, Jacobian IK step, pre-empting joint motion
  with its force reaction, waiting 40 ms of robot time, reading pose, wrench and the rig's probe);
- **bare**: the same pre-empting joint motion and 40 ms wait, nothing else (the floor the driver
  cannot go below on this simulator).

Each step's wall-clock and robot-time period; p50 and p99 of both, steps per wall second, and the
driver's rate as a ratio of the bare loop's. Actions alternate up and down inside the vial, clear
of the wall.

    python benchmarks/franka_control.py --steps 300
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import franky
import numpy as np

from workflows.robots.franka import make_scraping_robot
from workflows.robots.franka.launch import start_loopback_rig, stop_rig
from workflows.scraping.params import ScrapeParams


def _stats(wall: list[float], robot: list[float]) -> dict[str, float]:
    w, r = np.asarray(wall) * 1000, np.asarray(robot) * 1000
    return {
        "steps_per_s": round(len(w) / (w.sum() / 1000), 2),
        "wall_ms_p50": round(float(np.percentile(w, 50)), 2),
        "wall_ms_p99": round(float(np.percentile(w, 99)), 2),
        "robot_ms_p50": round(float(np.percentile(r, 50)), 2),
        "robot_ms_p99": round(float(np.percentile(r, 99)), 2),
        "robot_time_per_wall_s": round(float(r.sum() / w.sum()), 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300, help="control steps per loop")
    args = parser.parse_args()
    loopback = start_loopback_rig()
    rig, entry = loopback.process, loopback.entry()
    try:
        robot = make_scraping_robot(ScrapeParams(policy="scripted"), entry)
        robot.take_tool()
        robot.start_pass(0, 0, 0)
        up_down = [np.array([0.0, 0.0, -0.4]), np.array([0.0, 0.0, 0.4])]
        wall, sim = [], []
        for i in range(args.steps):
            w0, r0 = time.perf_counter(), robot._robot_time()
            robot.step(up_down[(i // 5) % 2])
            wall.append(time.perf_counter() - w0)
            sim.append(robot._robot_time() - r0)
        driver = _stats(wall, sim)
        bare_wall, bare_sim = [], []
        arm = robot.robot
        for i in range(args.steps):
            w0, r0 = time.perf_counter(), robot._robot_time()
            q = np.asarray(arm.current_joint_positions)
            q[5] += 0.002 if (i // 5) % 2 else -0.002
            arm.move(franky.JointMotion(q.tolist(), return_when_finished=False), asynchronous=True)
            robot._wait_robot_time(robot.control_period, "benchmarking")
            bare_wall.append(time.perf_counter() - w0)
            bare_sim.append(robot._robot_time() - r0)
        bare = _stats(bare_wall, bare_sim)
        robot.close()
    finally:
        stop_rig(rig)
    print(
        json.dumps(
            {
                "machine": f"{platform.machine()} Python {platform.python_version()}",
                "cores_allowed": len(os.sched_getaffinity(0)),
                "load_average_1min": round(os.getloadavg()[0], 2),
                "steps": args.steps,
                "driver": driver,
                "bare": bare,
                "driver_vs_bare_rate": round(driver["steps_per_s"] / bare["steps_per_s"], 3),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
