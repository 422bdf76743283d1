"""The ``scrapelab`` command."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence

from pydantic import ValidationError


def _demo(args: argparse.Namespace) -> int:
    """Run scripted scraping episodes (no learning) and print what they achieved, as JSON lines."""
    import gymnasium as gym

    import workflows  # noqa: F401  (registers the environments)
    from workflows.scripted import ScriptedScraper

    env = gym.make(args.env, vial={"in_rack": not args.free_vial})
    controller = ScriptedScraper(env.unwrapped.spec_)  # type: ignore[attr-defined]
    for episode in range(args.episodes):
        obs, info = env.reset(seed=args.seed + episode)
        steps, contact_steps, peak_force, ret = 0, 0, 0.0, 0.0
        terminated = truncated = False
        while not (terminated or truncated):
            action, _ = controller.predict(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            steps += 1
            ret += float(reward)
            contact_steps += int(info["wall_contact"])
            peak_force = max(peak_force, float(abs(info["force"]).max()))
        result = {
            "env": args.env,
            "seed": args.seed + episode,
            "success": bool(info["is_success"]),
            "steps": steps,
            "return": round(ret, 3),
            "contact_ratio": round(contact_steps / steps, 3),
            "peak_force_n": round(peak_force, 2),
            "powder_removed": round(1.0 - float(info["powder_remaining"]), 4),
        }
        print(json.dumps(result), flush=True)
    env.close()
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="scrapelab", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run scripted scraping episodes in simulation and print the results")
    demo.add_argument(
        "--env",
        default="scrapelab/PandaScrape-v0",
        choices=["scrapelab/PandaScrape-v0", "scrapelab/PandaInsertScrape-v0"],
    )
    demo.add_argument("--episodes", type=int, default=1)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--free-vial", action="store_true", help="vial free on the bench instead of in a rack")
    demo.set_defaults(func=_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    if getattr(args, "episodes", 1) < 1:
        print("scrapelab: --episodes must be at least 1", file=sys.stderr)
        return 2
    try:
        return int(args.func(args))
    except ValidationError as err:
        print(f"scrapelab: invalid parameters:\n{err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
