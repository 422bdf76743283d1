"""The edge where each kind of job is wired: a run with its telemetry, its commands and its files.

One function per job kind, used by the worker process (``server/worker.py``) and by the CLI for
runs in a terminal: what a job does and what it records (its ``recording.rrd``, its messages) is
the same wherever it runs. Each takes the job's directory, its parameters, the sink for its
messages, the job's command source and ``report``, which records the job's end as soon as it is
known, and returns the job's outcome (state, reason, result).
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from workflows import job_environ
from workflows.files import JsonLinesTail
from workflows.messages import CommandName, Message, MetricsMessage, ProgressMessage, ResultMessage, to_wire
from workflows.protocols import CommandQueue, CommandSource, Sink
from workflows.stop_signals import on_stop_signal

logger = logging.getLogger(__name__)

if TYPE_CHECKING:
    from workflows.training.evaluation import EpisodeObserver, ObserveEvaluation


class Stopped(Exception):
    """SIGTERM reached a job with no cooperative stop of its own."""


Report = Callable[[dict[str, Any]], None]


def run_scrape_job(
    run_dir: Path,
    params: dict[str, Any],
    sink: Sink,
    commands: CommandQueue,
    report: Report,
    robot: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """``robot``: the robot the service resolved for the job (name, kind, address, port, config);
    None in a terminal: the simulation."""
    from workflows.scraping.params import ScrapeParams
    from workflows.scraping.runner import run_scrape
    from workflows.telemetry.job import run_telemetry
    from workflows.telemetry.scene import ScrapeScene

    def on_sigterm(signum: int, _frame: FrameType | None) -> None:
        commands.put("abort", by=f"signal {signal.Signals(signum).name}")

    on_stop_signal(on_sigterm)

    def recording_sink(msg: Message) -> None:
        sink(msg)
        if isinstance(msg, ProgressMessage):  # after each pass: the run's metrics over time
            record = {k: v for k, v in to_wire(msg).items() if k not in ("v", "type")}
            sink(MetricsMessage(record=record))

    scrape = ScrapeParams.model_validate(params)
    try:
        scene = ScrapeScene.for_run(scrape)
        with run_telemetry(scene, run_dir, name=f"scrape {run_dir.name}", recording_id=run_dir.name) as telemetry:
            summary = run_scrape(
                scrape, run_dir=run_dir, sink=recording_sink, commands=commands, telemetry=telemetry, robot_entry=robot
            )
            compact = {k: v for k, v in summary.items() if k not in ("per_pass", "events", "params")}
            outcome = {"state": summary["state"], "reason": summary["reason"], "result": compact}
            if robot is not None:  # run_scrape has closed its connection: the arm is free now
                outcome["robot_released"] = True
            telemetry(ResultMessage(state=summary["state"], reason=summary["reason"], summary=compact))
            try:
                telemetry.finish_recording()  # a job reported done has its recording.rrd complete
            except RuntimeError as err:
                if outcome["state"] != "aborted":
                    raise
                # Stopped as the operator asked, whatever became of its recorder: the service
                # rebuilds the recording from the run's messages, as for a killed run.
                logger.warning("job %s: %s; it is rebuilt from the run's messages", run_dir.name, err)
            report(outcome)  # the run's end is known now; closing its live views below takes seconds
    except Exception as err:
        # An abort that arrived while the run was starting (the escalation's SIGTERM reaches the
        # telemetry processes too) ends it as the operator asked, not as a failure of its own.
        aborts = [command for command in commands.poll() if command.cmd is CommandName.abort]
        if not aborts:
            raise
        reason = f"aborted by {aborts[0].by} while it was starting ({type(err).__name__}: {err})"
        return {"state": "aborted", "reason": reason, "result": None}
    return outcome


def run_train_job(
    run_dir: Path, params: dict[str, Any], sink: Sink, commands: CommandQueue, report: Report
) -> dict[str, Any]:
    from workflows.training.config import TrainParams
    from workflows.training.experiment import run_experiment
    from workflows.training.supervision import StopFlag
    from workflows.training.trainer import train

    job = TrainParams.model_validate(params)
    config = job.train_config()
    seeds = job.seeds
    watcher = TrainingWatcher(run_dir, seeds, sink)
    watcher.start()
    stop_file = run_dir / "STOP"
    stop_on_abort(commands, stop_file)
    if seeds:  # each seed is a `scrapelab train` process: the CLI records its evaluations
        from workflows.training.ray_seeds import seeds_on_ray

        on_ray = seeds_on_ray()  # on a Ray cluster: its seeds spread over the nodes
        capacity = on_ray.capacity if on_ray is not None else None
        summary = run_experiment(config, seeds, run_dir, workers=job.workers, start_seed=on_ray, capacity=capacity)
        watcher.stop()
        failed = {seed: code for seed, code in summary["exit_codes"].items() if code != 0}
        if stop_file.exists():
            return {"state": "aborted", "reason": "stopped on request", "result": _experiment_result(summary)}
        if failed:
            why = summary.get("seed_failures", {})
            reason = "seeds failed: " + ", ".join(
                f"seed {s} ({why.get(s) or f'exit code {c}'})" for s, c in failed.items()
            )
            return {"state": "failed", "reason": reason, "result": _experiment_result(summary)}
        return {"state": "succeeded", "reason": f"{len(seeds)} seeds trained", "result": _experiment_result(summary)}
    stop = StopFlag(stop_file)
    stop.install_signal_handlers()
    result = train(config, run_dir, stop=stop, observe=record_training_evaluations(run_dir))
    watcher.stop()
    if result["end"] == "stopped":
        return {"state": "aborted", "reason": f"stopped: {result['stop_reason']}", "result": result}
    return {"state": "succeeded", "reason": f"trained {result['steps']} steps", "result": result}


def stop_on_abort(commands: CommandSource, stop_file: Path) -> threading.Thread:
    """Training stops cooperatively by its ``STOP`` file (the trainer checks it every step, an
    experiment forwards it to every seed): an operator's abort creates it."""

    def wait_for_abort() -> None:
        while True:
            command = commands.wait(timeout=1.0)
            if command is not None and command.cmd is CommandName.abort:
                stop_file.touch()
                return

    thread = threading.Thread(target=wait_for_abort, name="train-abort", daemon=True)
    thread.start()
    return thread


def _experiment_result(summary: dict[str, Any]) -> dict[str, Any]:
    result = {"seeds": summary["seeds"], "table": summary["table"], "exit_codes": summary["exit_codes"]}
    if "nodes" in summary:  # on a Ray cluster: which node each seed ran on
        result["nodes"] = summary["nodes"]
    return result


def run_evaluate_job(
    run_dir: Path, params: dict[str, Any], sink: Sink, commands: CommandQueue, report: Report
) -> dict[str, Any]:
    from workflows.training.evaluation import EvaluateParams, run_evaluation

    def on_sigterm(signum: int, _frame: FrameType | None) -> None:
        raise Stopped(f"signal {signal.Signals(signum).name}")

    on_stop_signal(on_sigterm, (signal.SIGTERM,))
    evaluation = EvaluateParams.model_validate(params)
    record = run_evaluation(evaluation, run_dir=run_dir, observe=record_evaluation(run_dir))
    record.pop("per_episode")
    return {"state": "succeeded", "reason": f"evaluated on {record['episodes']} episodes", "result": record}


# -- what watches evaluation episodes: telemetry, wired here for the worker and the CLI ----------
def record_training_evaluations(run_dir: Path) -> ObserveEvaluation:
    """A training run's evaluation episodes, step by step, in ``run_dir/recording.rrd`` (and the
    service's live Rerun viewer, where ``SCRAPELAB_RERUN_GRPC`` names one)."""

    @contextlib.contextmanager
    def observe(env_kwargs: dict[str, Any], episodes: int) -> Iterator[EpisodeObserver]:
        from workflows.telemetry.evaluation_feed import EvaluationFeed
        from workflows.telemetry.job import RECORDING
        from workflows.telemetry.rerun_recording import RerunRecorder
        from workflows.telemetry.scene import ScrapeScene

        recorder = RerunRecorder(
            run_dir / RECORDING,
            scene=ScrapeScene.for_env(env_kwargs),
            grpc_url=job_environ.get("SCRAPELAB_RERUN_GRPC") or None,
            name=f"training {run_dir.name} evaluations",
        )
        try:
            yield EvaluationFeed(recorder.sink, episodes)
        finally:
            recorder.close()

    return observe


def record_evaluation(run_dir: Path) -> ObserveEvaluation:
    """An evaluation job's episodes as a run's telemetry: ``run_dir/recording.rrd`` and the live
    views where the service configures them (:func:`workflows.telemetry.job.run_telemetry`)."""

    @contextlib.contextmanager
    def observe(env_kwargs: dict[str, Any], episodes: int) -> Iterator[EpisodeObserver]:
        from workflows.telemetry.evaluation_feed import EvaluationFeed
        from workflows.telemetry.job import run_telemetry
        from workflows.telemetry.scene import ScrapeScene

        with run_telemetry(ScrapeScene.for_env(env_kwargs), run_dir, name=f"evaluate {run_dir.name}") as telemetry:
            yield EvaluationFeed(telemetry, episodes)

    return observe


class TrainingWatcher(threading.Thread):
    """Turns a training run's files (``progress.json``, ``metrics.jsonl``, per seed) into messages."""

    def __init__(self, run_dir: Path, seeds: list[int] | None, sink: Sink, period_s: float = 0.5) -> None:
        super().__init__(name="train-watcher", daemon=True)
        self.run_dir = run_dir
        self.seeds = seeds
        self.sink = sink
        self.period_s = period_s
        self._metrics = {name: JsonLinesTail(directory / "metrics.jsonl") for name, directory in self._dirs().items()}
        self._done = threading.Event()

    def stop(self) -> None:
        self._done.set()
        self.join(timeout=5)
        self.poll()  # the last evaluations and progress

    def run(self) -> None:
        while not self._done.wait(self.period_s):
            self.poll()

    def _dirs(self) -> dict[str, Path]:
        if not self.seeds:
            return {"": self.run_dir}
        return {f"seed_{s}": self.run_dir / f"seed_{s}" for s in self.seeds}

    def poll(self) -> None:
        from workflows.training.progress import read_progress

        per_seed = {}
        for name, directory in self._dirs().items():
            for record in self._metrics[name].read():
                self.sink(MetricsMessage(record=record, seed=name or None))
            progress = read_progress(directory)
            if progress is not None:
                per_seed[name] = progress
        if per_seed:
            self.sink(combine_progress(per_seed, len(self._dirs())))


def combine_progress(per_seed: dict[str, ProgressMessage], seeds: int) -> ProgressMessage:
    """One training job's progress: its run's, or over an experiment's ``seeds`` (each seed's own in
    ``seeds``, by name)."""
    if list(per_seed) == [""]:
        return per_seed[""]
    steps = sum(p.steps or 0 for p in per_seed.values())
    total = max(p.total_steps or 0 for p in per_seed.values()) * seeds
    rate = sum(p.steps_per_s or 0.0 for p in per_seed.values() if p.state == "running")
    return ProgressMessage(
        state="running",
        steps=steps,
        total_steps=total,
        steps_per_s=round(rate, 2),
        eta_s=round((total - steps) / rate, 1) if rate > 0 else None,
        seeds={
            name: {"state": p.state, "steps": p.steps, "stage": p.stage, "steps_per_s": p.steps_per_s}
            for name, p in per_seed.items()
        },
    )


RUNNERS = {"scrape": run_scrape_job, "train": run_train_job, "evaluate": run_evaluate_job}
