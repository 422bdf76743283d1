"""Sim-to-sim transfer: the shipped TQC policy through the Franka driver on franky-sim (MuJoCo, the
libfranka protocol) against the same policy on the pybullet simulation it was trained in.

Both run the full procedure (``run_scrape``) with the same parameters; the rig is started on a
loopback address of its own. Reported for each: passes that reached the goal, powder recovered,
passes cut by each force limit, peak |F| and |Fz|, contact ratio, the robot's time (simulated) and
the wall time.

A run that asks for a person (``needs_attention``: a stuck scraper, a reflex, a lost connection)
has nobody to answer it here: it is aborted at once, the figures so far are printed, and the script
ends with exit code 1 and the run's reason (it used to wait forever, printing nothing).

    python benchmarks/sim_to_sim.py --regions 24 --passes 5
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from typing import Any

import torch

from workflows.messages import Message, StateMessage
from workflows.protocols import CommandQueue
from workflows.robots.franka.launch import start_loopback_rig, stop_rig
from workflows.scraping.params import ScrapeParams
from workflows.scraping.runner import run_scrape

ABORTED_BY = "sim_to_sim (nobody to answer a run that needs attention)"


class AbortWhenAttentionIsNeeded:
    """A run's sink and commands: when the run asks for a person, it is aborted, and why is kept."""

    def __init__(self) -> None:
        self.commands = CommandQueue()
        self.attention: str | None = None

    def __call__(self, msg: Message, /) -> None:
        if isinstance(msg, StateMessage) and msg.state == "needs_attention" and self.attention is None:
            self.attention = msg.reason
            self.commands.put("abort", by=ABORTED_BY)


def _run(params: ScrapeParams, **robot: Any) -> tuple[dict[str, Any], str | None]:
    """The run's figures, and the reason it needed attention (None when it did not)."""
    watch = AbortWhenAttentionIsNeeded()
    summary = run_scrape(params, sink=watch, commands=watch.commands, **robot)
    figures = _figures(summary)
    if watch.attention is not None:
        figures["needed_attention"] = watch.attention
    return figures, watch.attention


def _figures(summary: dict[str, Any]) -> dict[str, Any]:
    passes = summary["per_pass"]
    return {
        "state": summary["state"],
        "passes_reached_goal": f"{summary['passes_reached_goal']}/{summary['passes_done']}",
        "powder_recovered": summary["powder_recovered"],
        "passes_cut_by_force_limit": summary["passes_cut"],
        "passes_cut_by": summary.get("passes_cut_by", {}),
        "peak_force_n": max((p["peak_force_n"] for p in passes), default=0.0),
        "peak_fz_n": max((p["peak_fz_n"] for p in passes), default=0.0),
        "mean_contact_ratio": round(sum(p["contact_ratio"] for p in passes) / max(len(passes), 1), 3),
        "mean_steps_per_pass": round(sum(p["steps"] for p in passes) / max(len(passes), 1), 1),
        "robot_time_s": summary["sim_time_s"],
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
    parser.add_argument("--skip-rig", action="store_true", help="only the pybullet run")
    parser.add_argument("--blade-stiffness", type=float, help="scraper.blade_stiffness, N/m (force_v1: 700)")
    parser.add_argument(
        "--no-press-cap", action="store_true", help="press_force_n: null (the policy alone keeps the force)"
    )
    parser.add_argument("--stuck", metavar="REGION:PASS", help="a simulated stuck scraper there (0-based)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    common: dict[str, Any] = {"policy": args.policy, "regions": args.regions, "passes": args.passes}
    if args.blade_stiffness is not None:  # pybullet's flexible blade; the rig's MuJoCo glass contact is its own
        common["scraper"] = {"blade_stiffness": args.blade_stiffness}
    if args.no_press_cap:
        common["press_force_n"] = None
    if args.only_regions:
        common["only_regions"] = args.only_regions
    if args.stuck:
        region, _, pass_index = args.stuck.partition(":")
        common["faults"] = [{"region": int(region), "pass": int(pass_index or 0)}]
    report: dict[str, Any] = {
        "machine": f"{platform.machine()} Python {platform.python_version()}",
        "cores_allowed": len(os.sched_getaffinity(0)),
        **common,
    }
    attention: dict[str, str] = {}
    if not args.skip_pybullet:
        report["pybullet"], said = _run(ScrapeParams.model_validate(common))
        if said is not None:
            attention["pybullet"] = said
    if not args.skip_rig:
        loopback = start_loopback_rig()
        rig, entry = loopback.process, loopback.entry()
        try:
            report["franka_rig"], said = _run(
                ScrapeParams.model_validate({**common, "robot": "rig"}), robot_entry=entry
            )
            if said is not None:
                attention["franka_rig"] = said
        finally:
            stop_rig(rig)
    report["load_average_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(report, indent=2), flush=True)
    if attention:
        said = "; ".join(
            f"the {engine} run needed attention and was aborted: {reason}" for engine, reason in attention.items()
        )
        raise SystemExit(f"sim_to_sim: {said}")


if __name__ == "__main__":
    main()
