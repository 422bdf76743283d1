"""Check a scraping policy against the force-aware skill's targets (issue 14, ``docs/results.md``).

    .venv/bin/python scripts/force_skill.py --policy default --out runs/skill_default
    .venv/bin/python scripts/force_skill.py --policy workflows/policies/tqc_force_band_v1.zip --out runs/skill_fb

Runs, with the simulated Panda (pybullet):

- ``rack_cap_off`` / ``rack_cap_on``: a full run (24 regions x 5 passes) on the training vial in its
  rack, with the controller's press cap off (``press_force_n: null``) and on (10 N, the default);
- ``free_cap_off``: the same run with the vial free on the bench, and an evaluation of 100 episodes
  of it (``eval_free``);
- ``eval_sizes``: evaluations on vials and scrapers of other sizes (radius 10-15 mm, height 50-65 mm,
  scraper 140-200 mm), 20 episodes each.

Each run's ``summary.json`` and each evaluation's ``result.json`` go under ``--out``; the table
(``skill.json`` and printed) is: passes reaching the goal, passes cut by the force limit, the peak
|F| of any pass (N), powder recovered, and for evaluations the success rate, the peak |F| and the
share of episodes above 20 N.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workflows.files import atomic_write_json  # noqa: E402
from workflows.scraping.params import ScrapeParams  # noqa: E402
from workflows.scraping.runner import run_scrape  # noqa: E402
from workflows.training.evaluation import EvaluateParams, run_evaluation  # noqa: E402

RADII = (0.010, 0.0125, 0.015)
HEIGHTS = (0.050, 0.065)
SCRAPERS = (0.14, 0.20)
NOMINAL: dict[str, Any] = {"randomisation": {}}  # a policy trained with randomisation is evaluated on the vial named


def full_run(
    policy: str, out: Path, *, cap: float | None, in_rack: bool, regions: int, passes: int, scraper: dict[str, Any]
) -> dict[str, Any]:
    params = ScrapeParams(
        policy=policy,
        regions=regions,
        passes=passes,
        press_force_n=cap,
        vial={"in_rack": in_rack},
        scraper=scraper,
        seed=0,
    )
    summary = run_scrape(params, run_dir=out)
    per_pass = summary["per_pass"]
    toppled = any(event["kind"] == "vial_toppled" for event in summary["events"])
    return {
        "state": summary["state"],
        "passes": len(per_pass),
        "reached_goal": summary["passes_reached_goal"],
        "cut": summary["passes_cut"],
        "peak_force_n": max((p["peak_force_n"] for p in per_pass), default=0.0),
        "passes_over_20n": sum(p["peak_force_n"] > 20.0 for p in per_pass),
        "powder_recovered": summary["powder_recovered"],
        "toppled": toppled,
        "duration_s": summary["duration_s"],
    }


def evaluation(policy: str, out: Path, env_kwargs: dict[str, Any], episodes: int) -> dict[str, Any]:
    params = EvaluateParams(policy=policy, episodes=episodes, seed=50_000, env_kwargs={**NOMINAL, **env_kwargs})
    result = run_evaluation(params, run_dir=out)
    return {
        "success_rate": result["success_rate"],
        "peak_force_n": result["peak_force_n"],
        "over_limit": result["over_limit"],
        "peak_tilt_deg": max(e["peak_tilt_deg"] for e in result["per_episode"]),
        "episodes": episodes,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="default", help="'default' (shipped) or a policy.zip")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--regions", type=int, default=24)
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=100, help="free-vial evaluation episodes")
    parser.add_argument("--size-episodes", type=int, default=20, help="episodes per other vial/scraper size")
    parser.add_argument("--only", nargs="*", default=None, help="run only these checks (names as in skill.json)")
    parser.add_argument(
        "--blade-stiffness",
        type=float,
        default=None,
        help="a flexible blade for every run and evaluation (scraper.blade_stiffness, N/m); default rigid",
    )
    args = parser.parse_args(argv)
    blade = {} if args.blade_stiffness is None else {"blade_stiffness": args.blade_stiffness}
    args.out.mkdir(parents=True, exist_ok=True)
    wanted = set(args.only) if args.only else None
    table: dict[str, Any] = {"policy": args.policy, "scraper": blade}

    def check(name: str, fn: Any, *a: Any, **kw: Any) -> None:
        if wanted is not None and name not in wanted:
            return
        started = time.monotonic()
        table[name] = fn(*a, **kw)
        print(f"{name}: {json.dumps(table[name])} ({time.monotonic() - started:.0f} s)", flush=True)
        atomic_write_json(args.out / "skill.json", table)

    size = {"regions": args.regions, "passes": args.passes, "scraper": blade}
    check("rack_cap_off", full_run, args.policy, args.out / "rack_cap_off", cap=None, in_rack=True, **size)
    check("rack_cap_on", full_run, args.policy, args.out / "rack_cap_on", cap=10.0, in_rack=True, **size)
    check("free_cap_off", full_run, args.policy, args.out / "free_cap_off", cap=None, in_rack=False, **size)
    check(
        "eval_free",
        evaluation,
        args.policy,
        args.out / "eval_free",
        {"vial": {"in_rack": False}, "scraper": blade},
        args.episodes,
    )
    sizes: dict[str, Any] = {}
    if wanted is None or "eval_sizes" in wanted:
        for radius, height, length in itertools.product(RADII, HEIGHTS, SCRAPERS):
            name = f"r{radius * 1000:g}mm_h{height * 1000:g}mm_s{length * 1000:g}mm"
            kwargs = {"vial": {"inner_radius": radius, "height": height}, "scraper": {"length": length, **blade}}
            sizes[name] = evaluation(args.policy, args.out / "eval_sizes" / name, kwargs, args.size_episodes)
            print(f"  {name}: {json.dumps(sizes[name])}", flush=True)
        table["eval_sizes"] = {
            "success_rate": sum(s["success_rate"] for s in sizes.values()) / len(sizes),
            "worst": min(s["success_rate"] for s in sizes.values()),
            "peak_force_n": max(s["peak_force_n"] for s in sizes.values()),
            "per_size": sizes,
        }
        atomic_write_json(args.out / "skill.json", table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
