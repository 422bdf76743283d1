"""Training speed on this machine, measured in one run.

1. Wall-clock and environment steps until evaluation success first reaches 90 % on Experiment I
   (scrapelab/PandaScrape-v0) with the ``cpu`` preset: a single-stage run promoted at 0.9, evaluated
   every ``--eval-every`` steps on 20 episodes (evaluation time is included in the wall-clock, and
   also reported apart).
2. Training steps per second (environment steps with their gradient steps, after learning starts)
   of the ``cpu`` and ``paper`` presets, one after the other in the same run, and their ratio.

    python benchmarks/training.py --seed 0 --eval-every 500
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import torch

from workflows.envs.config import START_INSIDE_TOP
from workflows.files import read_jsonl
from workflows.training.config import build_config
from workflows.training.envs import make_env
from workflows.training.trainer import build_model, train


def time_to_90(seed: int, eval_every: int, budget: int) -> dict[str, object]:
    stage = {"name": "main", "start": START_INSIDE_TOP.model_dump(), "max_steps": budget, "promote_at": 0.9}
    config = build_config("cpu", {"seed": seed, "curriculum": [stage], "eval": {"every": eval_every, "episodes": 20}})
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        result = train(config, Path(tmp))
        wall = time.perf_counter() - started
        evals = [r for r in read_jsonl(Path(tmp) / "metrics.jsonl") if r["type"] == "eval"]
    # The paper's criterion (the goal reached in contact, force not counted: goal_rate), as the
    # curriculum's promotion reads it; success within the force limits is reported beside it.
    hit = next((r for r in evals if r.get("goal_rate", r["success_rate"]) >= 0.9), None)
    return {
        "criterion": "goal_rate (the paper's; force not counted)",
        "reached_90": hit is not None,
        "success_within_limits_at_90": hit["success_rate"] if hit else None,
        "steps_to_90": hit["steps"] if hit else None,
        "wall_s_to_90": hit["wall_s"] if hit else None,
        "wall_s_total": round(wall, 1),
        "evaluations": len(evals),
        "final_steps": result["steps"],
    }


def training_rate(preset: str, steps: int, seed: int) -> float:
    config = build_config(preset, {"seed": seed})
    env = make_env(config.env_id, config.env_kwargs, START_INSIDE_TOP, for_training=True)
    model = build_model(config, env, tensorboard_dir=None)
    model.learn(total_timesteps=config.hyperparams.learning_starts + 50)  # fill the buffer, warm up
    started = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    rate = steps / (time.perf_counter() - started)
    env.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-every", type=int, default=500)
    parser.add_argument("--budget", type=int, default=20_000, help="give up on 90 %% after this many steps")
    parser.add_argument("--rate-steps", type=int, default=1_000, help="steps timed per preset")
    args = parser.parse_args()
    report: dict[str, object] = {
        "machine": f"{platform.machine()} {platform.python_version()} torch {torch.__version__} "
        f"threads {torch.get_num_threads()} cuda {torch.cuda.is_available()}",
        "time_to_90_cpu_preset": time_to_90(args.seed, args.eval_every, args.budget),
    }
    cpu = training_rate("cpu", args.rate_steps, args.seed)
    paper = training_rate("paper", args.rate_steps, args.seed)
    report["train_steps_per_s"] = {
        "cpu": round(cpu, 1),
        "paper": round(paper, 1),
        "paper_over_cpu": round(paper / cpu, 3),
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
