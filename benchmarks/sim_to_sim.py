"""Sim-to-sim transfer: the shipped TQC policy through the Franka driver on franky-sim (MuJoCo, the
libfranka protocol) against the same policy on the pybullet simulation it was trained in.

Both run the full procedure (``run_scrape``) with the same parameters; the rig is started on a
loopback address of its own. Reported for each: passes that reached the goal, powder recovered,
passes cut by the force limit, peak |F| and |Fz|, contact ratio, wall time.

    python benchmarks/sim_to_sim.py --regions 24 --passes 5
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from typing import Any

import torch

from workflows.robots.franka.launch import start_loopback_rig, stop_rig
from workflows.scraping.params import ScrapeParams
from workflows.scraping.runner import run_scrape


def _figures(summary: dict[str, Any]) -> dict[str, Any]:
    passes = summary["per_pass"]
    return {
        "state": summary["state"],
        "passes_reached_goal": f"{summary['passes_reached_goal']}/{summary['passes_done']}",
        "powder_recovered": summary["powder_recovered"],
        "passes_cut_by_force_limit": summary["passes_cut"],
        "peak_force_n": max((p["peak_force_n"] for p in passes), default=0.0),
        "peak_fz_n": max((p["peak_fz_n"] for p in passes), default=0.0),
        "mean_contact_ratio": round(sum(p["contact_ratio"] for p in passes) / max(len(passes), 1), 3),
        "mean_steps_per_pass": round(sum(p["steps"] for p in passes) / max(len(passes), 1), 1),
        "wall_s": summary["duration_s"],
        "real_time_factor": summary["real_time_factor"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--regions", type=int, default=24)
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--only-regions", type=int, nargs="*", help="scrape only these regions (of --regions)")
    parser.add_argument("--policy", default="default")
    parser.add_argument("--skip-pybullet", action="store_true", help="only the Franka run")
    parser.add_argument("--blade-stiffness", type=float, help="scraper.blade_stiffness, N/m (force_v1: 700)")
    parser.add_argument(
        "--no-press-cap", action="store_true", help="press_force_n: null (the policy alone keeps the force)"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    common: dict[str, Any] = {"policy": args.policy, "regions": args.regions, "passes": args.passes}
    if args.blade_stiffness is not None:  # pybullet's flexible blade; the rig's MuJoCo glass contact is its own
        common["scraper"] = {"blade_stiffness": args.blade_stiffness}
    if args.no_press_cap:
        common["press_force_n"] = None
    if args.only_regions:
        common["only_regions"] = args.only_regions
    report: dict[str, Any] = {
        "machine": f"{platform.machine()} Python {platform.python_version()}",
        "cores_allowed": len(os.sched_getaffinity(0)),
        **common,
    }
    if not args.skip_pybullet:
        report["pybullet"] = _figures(run_scrape(ScrapeParams(**common)))
    loopback = start_loopback_rig()
    rig, entry = loopback.process, loopback.entry()
    try:
        report["franka_rig"] = _figures(run_scrape(ScrapeParams(**common, robot="rig"), robot_entry=entry))
    finally:
        stop_rig(rig)
    report["load_average_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
