"""The ``scrapelab`` command."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from pydantic import BaseModel, ValidationError

from workflows import ENV_IDS
from workflows.envs.config import PowderProfile, PowderSpec
from workflows.scraping.params import RegionSelection, ScrapeParams
from workflows.training.config import DEFAULT_PRESET, EvalConfig, TrainConfig
from workflows.training.evaluation import EvaluateParams

if TYPE_CHECKING:
    from workflows.protocols import CommandQueue, Sink


def _demo(args: argparse.Namespace) -> int:
    """Run scripted scraping episodes (no learning) and print what they achieved, as JSON lines."""
    import gymnasium as gym

    import workflows.envs.registration  # noqa: F401  (registers the environments)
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

    from workflows.jobs import record_training_evaluations
    from workflows.training.config import build_config, load_config_file, paper_curriculum
    from workflows.training.experiment import run_experiment
    from workflows.training.progress import ProgressPrinter
    from workflows.training.supervision import StopFlag
    from workflows.training.trainer import train

    threads = os.environ.get("SCRAPELAB_TORCH_THREADS")
    if threads:
        torch.set_num_threads(int(threads))
    if args.config:
        config = load_config_file(Path(args.config), preset=args.preset)
    else:
        config = build_config(DEFAULT_PRESET if args.preset is None else args.preset)
    updates = _given(algo=args.algo, env_id=args.env, steps=args.steps, seed=args.seed)
    eval_updates = _given(every=args.eval_every, episodes=args.eval_episodes, final_episodes=args.final_eval_episodes)
    if eval_updates:
        updates["eval"] = {**config.eval.model_dump(), **eval_updates}
    if updates:
        config = config.model_validate({**config.model_dump(), **updates})
    if args.curriculum and not config.curriculum:
        config = config.model_validate(
            {**config.model_dump(), "curriculum": [s.model_dump() for s in paper_curriculum(config.steps)]}
        )
    run_dir = Path(args.out)
    if args.seeds:  # each seed is this command again, in its own process
        summary = run_experiment(config, list(args.seeds), run_dir, workers=args.workers)
        print(json.dumps({"out": str(run_dir), "seeds": summary["seeds"], "table": summary["table"]}), flush=True)
        return 0 if all(code == 0 for code in summary["exit_codes"].values()) else 1
    stop = StopFlag(run_dir / "STOP")
    stop.install_signal_handlers()
    result = train(
        config,
        run_dir,
        reporter=ProgressPrinter(f"{config.algo.value} seed {config.seed}"),
        stop=stop,
        observe=record_training_evaluations(run_dir),  # recording.rrd, as a training job's
    )
    print(json.dumps({"out": str(run_dir), **result}), flush=True)
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    """Evaluate a saved policy (policy.zip) on K episodes, on its training geometry or another."""
    from workflows.jobs import record_evaluation
    from workflows.training.evaluation import run_evaluation

    raw = {"policy": args.model, **_given(episodes=args.episodes, seed=args.seed, env_id=args.env)}
    if args.env_kwargs:
        raw["env_kwargs"] = json.loads(args.env_kwargs)
    params = EvaluateParams.model_validate(raw)
    run_dir = Path(args.out) if args.out else None
    if run_dir is not None:  # wired as an evaluation job is: result.json and recording.rrd
        run_dir.mkdir(parents=True, exist_ok=True)
    record = run_evaluation(params, run_dir=run_dir, observe=record_evaluation(run_dir) if run_dir else None)
    record.pop("per_episode")
    print(json.dumps({"model": args.model, **record}), flush=True)
    return 0


def _scrape(args: argparse.Namespace) -> int:
    """A full scraping run in simulation, wired as a service job is (its ``summary.json`` and
    ``recording.rrd`` in --out); JSON-lines protocol with --protocol, for people otherwise."""
    import signal

    from workflows.jobs import run_scrape_job
    from workflows.messages import ResultMessage
    from workflows.protocols import CommandQueue

    params = _scrape_params(args)
    run_dir = Path(args.out)
    run_dir.mkdir(parents=True, exist_ok=True)
    commands = CommandQueue()
    if args.protocol:
        sink = json_lines_sink(sys.stdout)
        read_commands(sys.stdin, commands, on_error=sink)
    else:
        sink = _human_sink(commands, interactive=sys.stdin.isatty())
    reported: list[dict[str, Any]] = []

    def report(outcome: dict[str, Any]) -> None:
        """The run's end, once: the result message (--protocol) or a line for the person."""
        if reported:
            return
        reported.append(outcome)
        if args.protocol:
            sink(ResultMessage(state=outcome["state"], reason=outcome["reason"], summary=outcome["result"]))
        else:
            print(_ending(outcome, run_dir), flush=True)

    # The job turns SIGINT and SIGTERM into an abort (a safe stop); the caller's handlers come back after.
    handlers = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        outcome = run_scrape_job(run_dir, params.model_dump(mode="json", by_alias=True), sink, commands, report)
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
    report(outcome)
    return 0 if outcome["state"] == "succeeded" else 1


def _ending(outcome: dict[str, Any], run_dir: Path) -> str:
    """How a run ended, for a person: its result and where its files are."""
    line = f"{outcome['state']}: {outcome['reason']}"
    result = outcome["result"]
    if result is not None:
        line += (
            f"; powder recovered {result['powder_recovered']:.1%}, {result['passes_done']} passes in "
            f"{result['duration_s']:.1f} s (real-time factor {result['real_time_factor']})"
        )
    return f"{line}; summary in {run_dir / 'summary.json'}, recording in {run_dir / 'recording.rrd'}"


def _scrape_params(args: argparse.Namespace) -> ScrapeParams:
    """``--params``, then each flag given over it; a flag left out leaves ``--params`` (or the default)."""
    raw = json.loads(args.params) if args.params else {}
    if not isinstance(raw, dict):
        raise ValueError(f"--params takes a JSON object, e.g. '{{\"regions\": 6}}', not {args.params!r}")
    raw.update(
        _given(
            policy=args.policy,
            regions=args.regions,
            passes=args.passes,
            force_limit_n=args.force_limit,
            powder_target=args.powder_target,
            region_selection=args.select,
            seed=args.seed,
        )
    )
    if args.powder is not None:
        raw["powder"] = _merged(raw.get("powder"), profile=args.powder)
    if args.free_vial:
        raw["vial"] = _merged(raw.get("vial"), in_rack=False)
    if args.stuck is not None:
        raw["faults"] = [_stuck_fault(spec) for spec in args.stuck]
    return ScrapeParams.model_validate(raw)


def _given(**flags: object) -> dict[str, object]:
    """The flags given on the command line: argparse leaves the others None, so that a default is
    written once, in the parameters' model, and never overwrites a value from a file or ``--params``."""
    return {name: value for name, value in flags.items() if value is not None}


def _default(model: type[BaseModel], field: str) -> object:
    """A field's default, for a flag's help."""
    return model.model_fields[field].default


def _merged(given: object, **fields: object) -> object:
    """A nested model's fields from ``--params`` with a flag's fields over them."""
    if given is None:
        return fields
    if isinstance(given, dict):
        return {**given, **fields}
    return given  # not a mapping: validation says what is wrong with it


def _stuck_fault(spec: str) -> dict[str, int]:
    region, _, pass_index = spec.partition(":")
    if not (region.isdigit() and pass_index.isdigit()):
        raise ValueError(f"--stuck takes REGION:PASS (numbers from 0), not {spec!r}")
    return {"region": int(region), "pass": int(pass_index)}


def _human_sink(commands: CommandQueue, interactive: bool) -> Sink:
    """Progress lines for a person; when the run needs attention, ask reset/abort at the terminal."""
    from workflows.messages import EventKind, EventMessage, Message, ProgressMessage, StateMessage

    quiet = {EventKind.tool_taken, EventKind.tool_returned, EventKind.vial_rotated}

    def ask() -> None:
        while True:
            answer = input("The scraper is stuck. Free it by hand, then type reset (or abort): ").strip().lower()
            if answer in ("reset", "abort"):
                commands.put(answer, by="terminal")
                return

    def sink(msg: Message, /) -> None:
        if isinstance(msg, ProgressMessage) and msg.pass_index == 0 and msg.region is not None:
            print(
                f"region {msg.region + 1} of {msg.regions}: powder recovered {msg.powder_recovered or 0.0:.1%}",
                flush=True,
            )
        elif isinstance(msg, EventMessage) and msg.kind not in quiet:
            print(f"  {msg.kind.value}: {msg.message}", flush=True)
        elif isinstance(msg, StateMessage) and msg.state == "needs_attention":
            print(f"NEEDS ATTENTION: {msg.reason}", flush=True)
            if interactive:
                import threading

                threading.Thread(target=ask, daemon=True).start()
            else:
                print("(not a terminal: aborting; use --protocol to send reset from a supervisor)", flush=True)
                commands.put("abort", by="cli")

    return sink


# -- the JSON-lines protocol of ``scrapelab scrape --protocol`` (messages out, commands in) ---------
def json_lines_sink(stream: IO[str]) -> Sink:
    """Each message as one JSON line of the run-message vocabulary (flushed: a reader sees each
    one as it happens)."""
    from workflows.messages import Message, to_wire

    lock = threading.Lock()

    def write(msg: Message, /) -> None:
        line = json.dumps(to_wire(msg))
        with lock:
            stream.write(line + "\n")
            stream.flush()

    return write


def read_commands(stream: IO[str], commands: CommandQueue, on_error: Sink | None = None) -> threading.Thread:
    """Feed JSON-line commands from ``stream`` (a supervisor's pipe) into ``commands``; a line that
    is not a command is reported to ``on_error`` as a ``bad_command`` event and skipped."""
    from workflows.messages import EventKind, EventMessage, parse_command

    def pump() -> None:
        for line in stream:
            if not line.strip():
                continue
            try:
                commands.put_command(parse_command(json.loads(line)))
            except ValueError as err:  # json.JSONDecodeError is one
                if on_error is not None:
                    on_error(EventMessage(kind=EventKind.bad_command, message=f"{err} (line {line.strip()[:80]!r})"))

    thread = threading.Thread(target=pump, name="scrape-commands", daemon=True)
    thread.start()
    return thread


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
    demo.add_argument("--env", default=ENV_IDS[0], choices=ENV_IDS)
    demo.add_argument("--episodes", type=int, default=1)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--free-vial", action="store_true", help="vial free on the bench instead of in a rack")
    demo.set_defaults(func=_demo)

    # Flags that set a parameter default to None: the model's default applies unless one is given.
    train = sub.add_parser("train", help="train TQC or SAC with HER (one seed, or --seeds for an experiment)")
    train.add_argument("--algo", choices=["tqc", "sac"], help=f"default {_default(TrainConfig, 'algo')}")
    train.add_argument("--env", choices=ENV_IDS, help=f"default {_default(TrainConfig, 'env_id')}")
    train.add_argument(
        "--preset",
        help=f"hyperparameter preset of workflows/training/hyperparams.yml (default {DEFAULT_PRESET}, "
        "or the --config file's)",
    )
    train.add_argument("--config", help="YAML run config (preset, hyperparams, curriculum, eval, env_kwargs)")
    train.add_argument("--steps", type=int, help="environment steps (the whole budget without a curriculum)")
    train.add_argument("--seed", type=int)
    train.add_argument("--seeds", type=int, nargs="+", help="run an experiment over these seeds")
    train.add_argument("--workers", type=int, help="parallel seeds (default: the number of cores)")
    train.add_argument("--curriculum", action="store_true", help="use the config's curriculum, or the paper's")
    train.add_argument("--eval-every", type=int, help=f"environment steps (default {_default(EvalConfig, 'every')})")
    train.add_argument("--eval-episodes", type=int, help=f"default {_default(EvalConfig, 'episodes')}")
    train.add_argument(
        "--final-eval-episodes",
        type=int,
        help="when training ends, evaluate the kept policy (the best evaluation's) on this many fresh episodes "
        f"(default {_default(EvalConfig, 'final_episodes')}: none)",
    )
    train.add_argument("--out", required=True, help="run directory")
    train.set_defaults(func=_train)

    ev = sub.add_parser("evaluate", help="evaluate a saved policy.zip")
    ev.add_argument("--model", required=True, help="a policy.zip or a run's model_*.zip, or 'default' (shipped)")
    ev.add_argument("--episodes", type=int, help=f"default {_default(EvaluateParams, 'episodes')}")
    ev.add_argument("--seed", type=int, help=f"seed of the first episode (default {_default(EvaluateParams, 'seed')})")
    ev.add_argument("--env", choices=ENV_IDS, help="default: the env the policy was trained on")
    ev.add_argument("--out", help="a directory for result.json and the episodes' recording.rrd (default: none)")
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

    sc = sub.add_parser(
        "scrape",
        help="run the full scraping procedure in simulation",
        description="Flags given override the same parameters in --params; flags left out do not.",
    )
    sc.add_argument(
        "--policy",
        help=f"default (the shipped TQC), scripted, or a policy.zip (default: {_default(ScrapeParams, 'policy')!r})",
    )
    sc.add_argument("--regions", type=int, help=f"default {_default(ScrapeParams, 'regions')}")
    sc.add_argument("--passes", type=int, help=f"per region (default {_default(ScrapeParams, 'passes')})")
    sc.add_argument(
        "--force-limit", type=float, help=f"|Fz| limit, N (default {_default(ScrapeParams, 'force_limit_n')})"
    )
    sc.add_argument(
        "--powder-target",
        type=float,
        help="fraction of the powder to recover; less is reported as 'target not met' "
        f"(default {_default(ScrapeParams, 'powder_target')})",
    )
    sc.add_argument(
        "--select",
        choices=[s.value for s in RegionSelection],
        help=f"all regions, or those with powder (default {_default(ScrapeParams, 'region_selection')})",
    )
    sc.add_argument(
        "--powder", choices=[p.value for p in PowderProfile], help=f"default {_default(PowderSpec, 'profile')}"
    )
    sc.add_argument("--free-vial", action="store_true", help="vial free on the bench instead of in a rack")
    sc.add_argument("--stuck", action="append", metavar="REGION:PASS", help="simulate a stuck scraper there")
    sc.add_argument("--seed", type=int, help=f"default {_default(ScrapeParams, 'seed')}")
    sc.add_argument("--params", help="parameters as a JSON object (vial, scraper, powder, total_force_limit_n, ...)")
    sc.add_argument("--protocol", action="store_true", help="JSON-lines messages on stdout, commands on stdin")
    sc.add_argument("--out", required=True)
    sc.set_defaults(func=_scrape)

    rig = sub.add_parser(
        "franka-sim",
        help="run a franky-sim scraping rig (simulated Franka, vial, scraper, powder) for the Franka driver",
    )
    rig.add_argument("--host", default="127.0.0.1", help="loopback address for libfranka's ports (default 127.0.0.1)")
    rig.add_argument("--side-port", type=int, default=21337, help="the rig's side channel port (default 21337)")
    rig.add_argument("--vial", help="the vial as a JSON object (VialSpec fields)")
    rig.add_argument("--scraper", help="the scraper as a JSON object (ScraperSpec fields)")
    rig.add_argument("--powder", choices=[p.value for p in PowderProfile], help="powder profile (default full)")
    rig.add_argument("--free-vial", action="store_true", help="vial free on the bench instead of in its rack")
    rig.add_argument("--realtime", type=float, default=1.0, help="speed cap, x real time (0: as fast as it can)")
    rig.add_argument(
        "--tool",
        choices=["flange", "gripper"],
        default="flange",
        help="flange: scraper bolted to the hand (default); gripper: standing in its holder, for the Franka Hand",
    )
    rig.add_argument("--holder", help="the holder's place (the blade tip's, base frame) as x,y,z in m")
    rig.set_defaults(func=_franka_sim)

    srv = sub.add_parser("serve", help="start the supervision service (REST API, dashboard, job runner)")
    srv.add_argument("--host", help="address to listen on (default 127.0.0.1; beyond loopback needs tokens)")
    srv.add_argument("--port", type=int, help="port (default 8000)")
    srv.add_argument("--data-dir", help="database and job files (default ./data, or SCRAPELAB_DATA_DIR)")
    srv.set_defaults(func=_serve)
    return parser


def _franka_sim(args: argparse.Namespace) -> int:
    """Serve a simulated Franka scraping cell until SIGTERM; one JSON line on stdout when it listens.

    Fault controls (jam/unjam the scraper) and the powder map go over the rig's side channel
    (workflows/robots/franka/channel.py): simulation only; a real cell has none and its runs report
    the powder as not measured.
    """
    try:
        from workflows.robots.franka.rig import RigSpec, ScrapingRig
    except ImportError as err:
        raise ValueError(f"the Franka simulator cannot be loaded ({err}): pip install -e '.[franka]'") from None

    vial = json.loads(args.vial) if args.vial else {}
    if args.free_vial:
        vial["in_rack"] = False
    spec = RigSpec(
        host=args.host,
        side_port=args.side_port,
        vial=vial,
        scraper=json.loads(args.scraper) if args.scraper else {},
        powder=PowderSpec(profile=PowderProfile(args.powder)) if args.powder else PowderSpec(),
        realtime=args.realtime,
        tool=args.tool,
        **({"holder_position": tuple(float(v) for v in args.holder.split(","))} if args.holder else {}),
    )
    rig = ScrapingRig(spec)
    rig.on_ready = lambda: print(
        json.dumps({"ready": True, "host": spec.host, "side_channel": f"{spec.host}:{spec.side_port}"}), flush=True
    )
    rig.run()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    if getattr(args, "episodes", None) is not None and args.episodes < 1:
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
