"""The ``scrapelab`` command."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

if TYPE_CHECKING:
    from workflows.scraping.protocol import CommandQueue, Sink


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


def _train(args: argparse.Namespace) -> int:
    """Train one seed, or an experiment over several seeds (parallel processes), into --out."""
    import os
    from pathlib import Path

    import torch

    from workflows.training.config import build_config, load_config_file, paper_curriculum
    from workflows.training.experiment import run_experiment
    from workflows.training.progress import ProgressPrinter
    from workflows.training.supervision import StopFlag
    from workflows.training.trainer import train

    threads = os.environ.get("SCRAPELAB_TORCH_THREADS")
    if threads:
        torch.set_num_threads(int(threads))
    config = load_config_file(Path(args.config)) if args.config else build_config(args.preset)
    updates: dict[str, object] = {}
    for field, value in (("algo", args.algo), ("env_id", args.env), ("steps", args.steps), ("seed", args.seed)):
        if value is not None:
            updates[field] = value
    if args.eval_every or args.eval_episodes:
        updates["eval"] = {
            "every": args.eval_every or config.eval.every,
            "episodes": args.eval_episodes or config.eval.episodes,
        }
    if updates:
        config = config.model_validate({**config.model_dump(), **updates})
    if args.curriculum and not config.curriculum:
        config = config.model_validate(
            {**config.model_dump(), "curriculum": [s.model_dump() for s in paper_curriculum(config.steps)]}
        )
    out = Path(args.out)
    if args.seeds:
        summary = run_experiment(config, list(args.seeds), out, workers=args.workers)
        print(json.dumps({"out": str(out), "seeds": summary["seeds"], "table": summary["table"]}), flush=True)
        return 0 if all(code == 0 for code in summary["exit_codes"].values()) else 1
    stop = StopFlag(out / "STOP")
    stop.install_signal_handlers()
    result = train(config, out, reporter=ProgressPrinter(f"{config.algo.value} seed {config.seed}"), stop=stop)
    print(json.dumps({"out": str(out), **result}), flush=True)
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    """Evaluate a saved policy (policy.zip) on K episodes, on its training geometry or another."""
    from workflows.training.assessment import EvaluateParams, run_evaluation

    params = EvaluateParams(
        policy=args.model,
        episodes=args.episodes,
        seed=args.seed,
        env_id=args.env,
        env_kwargs=json.loads(args.env_kwargs) if args.env_kwargs else {},
    )
    record = run_evaluation(params)
    record.pop("per_episode")
    print(json.dumps({"model": args.model, **record}), flush=True)
    return 0


def _scrape(args: argparse.Namespace) -> int:
    """A full scraping run in simulation; JSON-lines protocol with --protocol, for people otherwise."""
    from pathlib import Path

    from workflows.scraping.params import ScrapeParams
    from workflows.scraping.protocol import CommandQueue, json_lines_sink, read_commands
    from workflows.scraping.runner import run_scrape

    raw: dict[str, object] = json.loads(args.params) if args.params else {}
    raw.update(policy=args.policy, regions=args.regions, passes=args.passes, seed=args.seed)
    raw["force_limit_n"] = args.force_limit
    raw["region_selection"] = args.select
    raw.setdefault("powder", {})
    raw["powder"] = {**raw["powder"], "profile": args.powder}  # type: ignore[dict-item]
    if args.free_vial:
        raw["vial"] = {**raw.get("vial", {}), "in_rack": False}  # type: ignore[dict-item]
    faults = []
    for spec in args.stuck or []:
        region, _, pass_index = spec.partition(":")
        if not (region.isdigit() and pass_index.isdigit()):
            raise ValueError(f"--stuck takes REGION:PASS (numbers from 0), not {spec!r}")
        faults.append({"region": int(region), "pass": int(pass_index)})
    raw["faults"] = faults
    params = ScrapeParams.model_validate(raw)
    commands = CommandQueue()
    if args.protocol:
        sink = json_lines_sink(sys.stdout)
        read_commands(sys.stdin, commands, on_error=sink)
    else:
        sink = _human_sink(commands, interactive=sys.stdin.isatty())
    summary = run_scrape(params, out_dir=Path(args.out), sink=sink, commands=commands)
    if not args.protocol:
        print(
            f"{summary['state']}: {summary['reason']}; powder recovered {summary['powder_recovered']:.1%}, "
            f"{summary['passes_done']} passes in {summary['duration_s']:.1f} s "
            f"(real-time factor {summary['real_time_factor']}); summary in {Path(args.out) / 'summary.json'}"
        )
    return 0 if summary["state"] == "succeeded" else 1


def _human_sink(commands: CommandQueue, interactive: bool) -> Sink:
    """Progress lines for a person; when the run needs attention, ask reset/abort at the terminal."""

    def ask() -> None:
        while True:
            answer = input("The scraper is stuck. Free it by hand, then type reset (or abort): ").strip().lower()
            if answer in ("reset", "abort"):
                commands.put(answer, by="terminal")
                return

    def sink(msg: dict[str, Any]) -> None:
        if msg["type"] == "progress" and msg["pass"] == 0:
            print(
                f"region {msg['region'] + 1} of {msg['regions']}: powder recovered {msg['powder_recovered']:.1%}",
                flush=True,
            )
        elif msg["type"] == "event" and msg["kind"] not in ("tool_taken", "tool_returned", "vial_rotated"):
            print(f"  {msg['kind']}: {msg['message']}", flush=True)
        elif msg["type"] == "state" and msg["state"] == "needs_attention":
            print(f"NEEDS ATTENTION: {msg['reason']}", flush=True)
            if interactive:
                import threading

                threading.Thread(target=ask, daemon=True).start()
            else:
                print("(not a terminal: aborting; use --protocol to send reset from a supervisor)", flush=True)
                commands.put("abort", by="cli")

    return sink


def _compare(args: argparse.Namespace) -> int:
    """Plot several experiments' mean success curves (± standard error) together."""
    from pathlib import Path

    from workflows.training.experiment import compare

    labels = args.labels.split(",") if args.labels else None
    if labels and len(labels) != len(args.experiments):
        raise ValueError(f"--labels has {len(labels)} names for {len(args.experiments)} experiments")
    compare([Path(e) for e in args.experiments], Path(args.out), labels=labels, title=args.title)
    print(json.dumps({"plot": args.out}))
    return 0


def _serve(args: argparse.Namespace) -> int:
    """Start the service (FastAPI on uvicorn); settings from SCRAPELAB_* variables and these flags."""
    from server.settings import Settings

    overrides = {k: v for k, v in (("host", args.host), ("port", args.port), ("data_dir", args.data_dir)) if v}
    try:
        settings = Settings(**overrides)
    except ValidationError as err:
        print(f"scrapelab serve: {_settings_refused(err, set(overrides))}", file=sys.stderr)
        return 2
    from server.app import serve  # after the settings: a refusal comes at once

    serve(settings)
    return 0


def _settings_refused(err: ValidationError, flags: set[str]) -> str:
    """One paragraph: which setting is wrong and why, never its value (API tokens are secrets)."""
    problems = []
    for error in err.errors(include_input=False, include_url=False, include_context=False):
        message = str(error["msg"]).removeprefix("Value error, ")
        if error["loc"]:
            field = str(error["loc"][0])
            name = f"SCRAPELAB_{field.upper()}" + (f" (--{field.replace('_', '-')})" if field in flags else "")
            message = f"{name}: {message}"
        problems.append(message)
    return (
        f"the settings are refused: {'; '.join(problems)}. "
        "Fix the SCRAPELAB_* environment variables (or the flags) and start it again."
    )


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

    train = sub.add_parser("train", help="train TQC or SAC with HER (one seed, or --seeds for an experiment)")
    train.add_argument("--algo", choices=["tqc", "sac"])
    train.add_argument("--env", choices=["scrapelab/PandaScrape-v0", "scrapelab/PandaInsertScrape-v0"])
    train.add_argument("--preset", default="cpu", help="hyperparameter preset of workflows/training/hyperparams.yml")
    train.add_argument("--config", help="YAML run config (preset, hyperparams, curriculum, eval, env_kwargs)")
    train.add_argument("--steps", type=int, help="environment steps (the whole budget without a curriculum)")
    train.add_argument("--seed", type=int)
    train.add_argument("--seeds", type=int, nargs="+", help="run an experiment over these seeds")
    train.add_argument("--workers", type=int, help="parallel seeds (default: the number of cores)")
    train.add_argument("--curriculum", action="store_true", help="use the config's curriculum, or the paper's")
    train.add_argument("--eval-every", type=int)
    train.add_argument("--eval-episodes", type=int)
    train.add_argument("--out", required=True, help="run directory")
    train.set_defaults(func=_train)

    ev = sub.add_parser("evaluate", help="evaluate a saved policy.zip")
    ev.add_argument("--model", required=True, help="a policy.zip or a run's model_*.zip, or 'default' (shipped)")
    ev.add_argument("--episodes", type=int, default=20)
    ev.add_argument("--seed", type=int, default=10_000)
    ev.add_argument("--env", choices=["scrapelab/PandaScrape-v0", "scrapelab/PandaInsertScrape-v0"])
    ev.add_argument(
        "--env-kwargs", help='JSON, e.g. \'{"vial": {"inner_radius": 0.009}, "scraper": {"length": 0.14}}\''
    )
    ev.set_defaults(func=_evaluate)

    cmp = sub.add_parser("compare", help="plot experiments (their aggregate.json) on one figure")
    cmp.add_argument("experiments", nargs="+", help="experiment directories made by train --seeds")
    cmp.add_argument("--out", required=True, help="PNG to write")
    cmp.add_argument("--labels", help="comma-separated legend labels, one per experiment")
    cmp.add_argument("--title", default="")
    cmp.set_defaults(func=_compare)

    sc = sub.add_parser("scrape", help="run the full scraping procedure in simulation")
    sc.add_argument("--policy", default="default", help="default (shipped TQC), scripted, or a policy.zip")
    sc.add_argument("--regions", type=int, default=24)
    sc.add_argument("--passes", type=int, default=5)
    sc.add_argument("--force-limit", type=float, default=20.0, help="|Fz| limit, N")
    sc.add_argument("--select", choices=["all", "powder"], default="all", help="all regions, or those with powder")
    sc.add_argument("--powder", choices=["full", "one_side", "patches"], default="full")
    sc.add_argument("--free-vial", action="store_true", help="vial free on the bench instead of in a rack")
    sc.add_argument("--stuck", action="append", metavar="REGION:PASS", help="simulate a stuck scraper there")
    sc.add_argument("--seed", type=int, default=0)
    sc.add_argument("--params", help="more parameters as JSON (vial, scraper, powder, total_force_limit_n, ...)")
    sc.add_argument("--protocol", action="store_true", help="JSON-lines messages on stdout, commands on stdin")
    sc.add_argument("--out", required=True)
    sc.set_defaults(func=_scrape)

    srv = sub.add_parser("serve", help="start the supervision service (REST API, dashboard, job runner)")
    srv.add_argument("--host", help="address to listen on (default 127.0.0.1; beyond loopback needs tokens)")
    srv.add_argument("--port", type=int, help="port (default 8000)")
    srv.add_argument("--data-dir", help="database and job files (default ./data, or SCRAPELAB_DATA_DIR)")
    srv.set_defaults(func=_serve)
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
    except (ValueError, FileNotFoundError) as err:
        print(f"scrapelab: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
