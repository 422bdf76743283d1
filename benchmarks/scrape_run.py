"""A full scraping run in simulation (24 regions x 5 passes, full coat), on one core.

For the shipped TQC policy and for the scripted controller, one after the other in the same run:
wall-clock, simulated time and real-time factor (simulated seconds per wall second), control
steps per second, passes that reached their goal, and powder recovered.

    taskset -c 0 python benchmarks/scrape_run.py --regions 24 --passes 5
"""

from __future__ import annotations

import argparse
import json
import os
import platform

import torch

from workflows.scraping.params import ScrapeParams
from workflows.scraping.runner import run_scrape


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--regions", type=int, default=24)
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--policies", nargs="+", default=["default", "scripted"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    report: dict[str, object] = {
        "machine": f"{platform.machine()} Python {platform.python_version()}",
        "cores_allowed": len(os.sched_getaffinity(0)),
        "regions": args.regions,
        "passes": args.passes,
    }
    for policy in args.policies:
        summary = run_scrape(ScrapeParams(policy=policy, regions=args.regions, passes=args.passes))
        report[policy] = {
            "state": summary["state"],
            "wall_s": summary["duration_s"],
            "sim_time_s": summary["sim_time_s"],
            "real_time_factor": summary["real_time_factor"],
            "control_steps_per_s": round(summary["control_steps"] / summary["duration_s"], 1),
            "passes_reached_goal": f"{summary['passes_reached_goal']}/{summary['passes_done']}",
            "powder_recovered": summary["powder_recovered"],
        }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
