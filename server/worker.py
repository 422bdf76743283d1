"""A job's worker process: ``python -m server.worker <job directory>``.

Runs one job (``job.json``) outside the web process and talks to the service through the files of
server/jobs/channel.py only, so the job keeps running, safely, while the service restarts. A worker
does not stop when the service goes away: a scraping run keeps its own force limits and waits for an
operator when stuck, and the restarted service re-attaches to it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

from server.jobs import channel
from workflows.scraping.protocol import CommandQueue, Sink, message
from workflows.training.artifacts import atomic_write_text, read_jsonl

logger = logging.getLogger("scrapelab.worker")


class Stopped(Exception):
    """SIGTERM reached a job with no cooperative stop of its own."""


Report = Callable[[dict[str, Any]], None]


def run_scrape_job(run_dir: Path, params: dict[str, Any], sink: Sink, report: Report) -> dict[str, Any]:
    from workflows.scraping.params import ScrapeParams
    from workflows.scraping.runner import run_scrape
    from workflows.telemetry.job import run_telemetry

    commands = CommandQueue()
    channel.CommandFileReader(run_dir, commands).start()

    def on_sigterm(signum: int, _frame: FrameType | None) -> None:
        commands.put("abort", by=f"signal {signal.Signals(signum).name}")

    signal.signal(signal.SIGTERM, on_sigterm)
    signal.signal(signal.SIGINT, on_sigterm)

    def recording_sink(msg: dict[str, Any]) -> None:
        sink(msg)
        if msg["type"] == "progress":  # after each pass: the run's metrics over time
            sink(message("metrics", record={k: v for k, v in msg.items() if k not in ("v", "type")}))

    scrape = ScrapeParams.model_validate(params)
    try:
        with run_telemetry(scrape, run_dir, name=f"scrape {run_dir.name}", recording_id=run_dir.name) as telemetry:
            summary = run_scrape(scrape, out_dir=run_dir, sink=recording_sink, commands=commands, telemetry=telemetry)
            compact = {k: v for k, v in summary.items() if k not in ("per_pass", "events", "params")}
            outcome = {"state": summary["state"], "reason": summary["reason"], "result": compact}
            telemetry.finish_recording()  # a job reported done has its recording.rrd complete
            report(outcome)  # the run's end is known now; closing its live views below takes seconds
    except Exception as err:
        # An abort that arrived while the run was starting (the escalation's SIGTERM reaches the
        # telemetry processes too) ends it as the operator asked, not as a failure of its own.
        aborts = [command for command in commands.poll() if command["cmd"] == "abort"]
        if not aborts:
            raise
        reason = f"aborted by {aborts[0].get('by')} while it was starting ({type(err).__name__}: {err})"
        return {"state": "aborted", "reason": reason, "result": None}
    return outcome


def run_train_job(run_dir: Path, params: dict[str, Any], sink: Sink, report: Report) -> dict[str, Any]:
    from server.jobs.params import TrainParams
    from workflows.training.experiment import run_experiment
    from workflows.training.supervision import StopFlag
    from workflows.training.trainer import train

    job = TrainParams.model_validate(params)
    config = job.train_config()
    seeds = job.seeds
    watcher = TrainingWatcher(run_dir, seeds, sink)
    watcher.start()
    stop_file = run_dir / "STOP"
    if seeds:
        summary = run_experiment(config, seeds, run_dir, workers=job.workers)
        watcher.stop()
        failed = {seed: code for seed, code in summary["exit_codes"].items() if code != 0}
        if stop_file.exists():
            return {"state": "aborted", "reason": "stopped on request", "result": _experiment_result(summary)}
        if failed:
            reason = "seeds failed: " + ", ".join(f"seed {s} (exit code {c})" for s, c in failed.items())
            return {"state": "failed", "reason": reason, "result": _experiment_result(summary)}
        return {"state": "succeeded", "reason": f"{len(seeds)} seeds trained", "result": _experiment_result(summary)}
    stop = StopFlag(stop_file)
    stop.install_signal_handlers()
    result = train(config, run_dir, stop=stop)
    watcher.stop()
    if result["end"] == "stopped":
        return {"state": "aborted", "reason": f"stopped: {result['stop_reason']}", "result": result}
    return {"state": "succeeded", "reason": f"trained {result['steps']} steps", "result": result}


def _experiment_result(summary: dict[str, Any]) -> dict[str, Any]:
    return {"seeds": summary["seeds"], "table": summary["table"], "exit_codes": summary["exit_codes"]}


def run_evaluate_job(run_dir: Path, params: dict[str, Any], sink: Sink, report: Report) -> dict[str, Any]:
    from workflows.training.assessment import EvaluateParams, run_evaluation

    def on_sigterm(signum: int, _frame: FrameType | None) -> None:
        raise Stopped(f"signal {signal.Signals(signum).name}")

    signal.signal(signal.SIGTERM, on_sigterm)
    record = run_evaluation(EvaluateParams.model_validate(params), out_dir=run_dir)
    record.pop("per_episode")
    return {"state": "succeeded", "reason": f"evaluated on {record['episodes']} episodes", "result": record}


class TrainingWatcher(threading.Thread):
    """Turns a training run's files (progress.json, metrics.jsonl, per seed) into messages."""

    def __init__(self, run_dir: Path, seeds: list[int] | None, sink: Sink, period_s: float = 0.5) -> None:
        super().__init__(name="train-watcher", daemon=True)
        self.run_dir = run_dir
        self.seeds = seeds
        self.sink = sink
        self.period_s = period_s
        self._seen: dict[str, int] = {}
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
        per_seed = {}
        for name, directory in self._dirs().items():
            records = read_jsonl(directory / "metrics.jsonl")
            for record in records[self._seen.get(name, 0) :]:
                self.sink(message("metrics", record=record, **({"seed": name} if name else {})))
            self._seen[name] = len(records)
            try:
                per_seed[name] = json.loads((directory / "progress.json").read_text())
            except (FileNotFoundError, json.JSONDecodeError):
                continue
        if per_seed:
            self.sink(message("progress", **combine_progress(per_seed, len(self._dirs()))))


def combine_progress(per_seed: dict[str, dict[str, Any]], seeds: int) -> dict[str, Any]:
    if list(per_seed) == [""]:
        return per_seed[""]
    steps = sum(p["steps"] for p in per_seed.values())
    total = max(p["total_steps"] for p in per_seed.values()) * seeds
    rates = [p["steps_per_s"] for p in per_seed.values() if p.get("state") == "running"]
    rate = sum(rates)
    return {
        "state": "running",
        "steps": steps,
        "total_steps": total,
        "steps_per_s": round(rate, 2),
        "eta_s": round((total - steps) / rate, 1) if rate > 0 else None,
        "seeds": {
            name: {k: p.get(k) for k in ("state", "steps", "stage", "steps_per_s")} for name, p in per_seed.items()
        },
    }


def lower_priority(nice: int) -> None:
    """Below the web process: requests stay fast while jobs use every core.

    .. warning:: A worker leads its own session, and Linux's autogroup scheduler shares the CPU
       between sessions before it looks at niceness: the session's own nice value must be set too.
    """
    if nice <= 0:
        return
    os.nice(nice)
    with contextlib.suppress(OSError):  # without the autogroup scheduler, the niceness alone counts
        Path("/proc/self/autogroup").write_text(f"{nice}\n")


RUNNERS = {"scrape": run_scrape_job, "train": run_train_job, "evaluate": run_evaluate_job}


def main(argv: list[str]) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if len(argv) != 1:
        print("usage: python -m server.worker <job directory>", file=sys.stderr)
        return 2
    run_dir = Path(argv[0]).resolve()
    lower_priority(int(os.environ.get("SCRAPELAB_WORKER_NICE", "0")))
    threads = os.environ.get("SCRAPELAB_TORCH_THREADS")
    if threads:
        import torch

        torch.set_num_threads(int(threads))
    job = json.loads((run_dir / channel.JOB_FILE).read_text())
    channel.Heartbeat(run_dir).start()
    sink = channel.MessageWriter(run_dir)
    started = time.time()
    reported: list[dict[str, Any]] = []

    def report(outcome: dict[str, Any]) -> None:
        """The job's end, for the service: a result message, then exit.json (its record of truth)."""
        if reported:
            return
        outcome["duration_s"] = round(time.time() - started, 3)
        sink(message("result", summary=outcome.get("result"), state=outcome["state"], reason=outcome["reason"]))
        atomic_write_text(run_dir / channel.EXIT, json.dumps(outcome, indent=2, default=str))
        reported.append(outcome)

    try:
        outcome = RUNNERS[job["kind"]](run_dir, job["params"], sink, report)
    except Stopped as stop:
        outcome = {"state": "aborted", "reason": f"stopped by {stop}", "result": None}
    except Exception as err:  # the job failed: record why, for the service and the operator
        logger.exception("job %s failed", job["id"])
        outcome = {
            "state": "failed",
            "reason": f"{type(err).__name__}: {err}",
            "result": None,
            "traceback": traceback.format_exc(limit=8),
        }
    report(outcome)
    sink.close()
    return 0 if outcome["state"] == "succeeded" else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
