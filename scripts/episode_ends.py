"""Where a policy's episodes start and end, relative to the vial: what a failing seed does.

    .venv/bin/python scripts/episode_ends.py runs/exp2_tqc_curriculum_48k_01/seed_1/policy.zip --episodes 100

Runs the policy on fresh episodes (seeds from 50,000, as a training run's ``final_eval``) of the
insert-and-scrape task from a curriculum stage's start region (``--start outside``, the paper's
final stage, by default) and prints, per episode and in sum, where the tool tip started and ended in
the vial's frame: its distance from the vial's axis (inside the glass below the inner radius, on or
in the wall up to the outer radius, outside beyond it), its height above the inner floor, and its
distance from the goal. ``--json`` writes the episodes to a file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workflows.training.config import START_INSIDE_TOP, START_OUTSIDE  # noqa: E402
from workflows.training.envs import make_env  # noqa: E402
from workflows.training.policy import load_policy  # noqa: E402
from workflows.training.trainer import FINAL_EVAL_SEED  # noqa: E402

STARTS = {"outside": START_OUTSIDE, "top_of_vial": START_INSIDE_TOP}
ENV_ID = "scrapelab/PandaInsertScrape-v0"


def where(radius_mm: float, inner_mm: float, outer_mm: float) -> str:
    if radius_mm < inner_mm:
        return "inside"
    return "in the wall" if radius_mm <= outer_mm else "outside"


def episode_ends(policy_path: Path, episodes: int, start: str) -> list[dict[str, Any]]:
    env = make_env(ENV_ID, {}, STARTS[start]).env
    policy = load_policy(policy_path, device="cpu").for_env(env)
    task = env.unwrapped.task  # type: ignore[attr-defined]
    rows = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=FINAL_EVAL_SEED + episode)
        inner, outer = task.vial.inner_radius * 1000, (task.vial.inner_radius + task.vial.wall_thickness) * 1000
        first = task.to_vial_frame(task.get_achieved_goal()) * 1000
        done, length, info = False, 0, dict[str, Any]()
        while not done:
            action, _ = policy.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done, length = terminated or truncated, length + 1
        last = task.to_vial_frame(task.get_achieved_goal()) * 1000
        goal = task.to_vial_frame(obs["desired_goal"]) * 1000
        start_r, end_r = math.hypot(first[0], first[1]), math.hypot(last[0], last[1])
        rows.append(
            {
                "seed": FINAL_EVAL_SEED + episode,
                "success": bool(info.get("is_success", False)),
                "length": length,
                "start_mm": [round(float(v), 1) for v in first],
                "end_mm": [round(float(v), 1) for v in last],
                "goal_mm": [round(float(v), 1) for v in goal],
                "end_radius_mm": round(end_r, 1),
                "end_where": where(end_r, inner, outer),
                "start_radius_mm": round(start_r, 1),
                "end_to_goal_mm": round(math.dist(last, goal), 1),
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy", type=Path, help="a policy.zip (a run's kept policy) or a shipped policy's file")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--start", choices=sorted(STARTS), default="outside", help="a curriculum stage's start region")
    parser.add_argument("--json", type=Path, help="write the episodes here")
    args = parser.parse_args(argv)
    if not args.policy.is_file():
        parser.error(f"{args.policy}: no such policy file")
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    rows = episode_ends(args.policy, args.episodes, args.start)
    print("seed    success  steps  start (x, y, z) mm      end (x, y, z) mm        end r mm  where        to goal mm")
    for row in rows:
        print(
            f"{row['seed']:<7} {row['success']!s:<8} {row['length']:<6} {row['start_mm']!s:<23} "
            f"{row['end_mm']!s:<23} {row['end_radius_mm']:<9} {row['end_where']:<12} {row['end_to_goal_mm']}"
        )
    successes = sum(row["success"] for row in rows)
    failed = [row for row in rows if not row["success"]]
    print(f"\n{successes}/{len(rows)} succeed; the failures end {dict(Counter(row['end_where'] for row in failed))}")
    for label, group in (("successes", [row for row in rows if row["success"]]), ("failures", failed)):
        if group:  # x in the vial's frame points to the wall the goals are on
            xs = [row["start_mm"][0] for row in group]
            to_goal = sorted(row["end_to_goal_mm"] for row in group)[len(group) // 2]
            print(f"{label}: start x {min(xs)} to {max(xs)} mm (goals' wall at +x); median end to goal {to_goal} mm")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
