"""Several seeds of one config, as parallel processes bounded by the cores, and their aggregate.

Each seed is a full training run in ``<run_dir>/seed_<S>`` started as its own ``scrapelab train``
process (one torch thread each), so a crash or a kill of one seed leaves the others running.
The aggregate is the mean and standard error of evaluation success over steps (``curve.png``,
``aggregate.json``) and a summary table (``summary.md``): final success, and the steps and
wall-clock at which each seed first reached 90 % success.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import yaml

from workflows import job_environ
from workflows.files import atomic_write_json, atomic_write_text, read_json, read_jsonl, write_atomically
from workflows.stop_signals import on_stop_signal
from workflows.training.config import TrainConfig

TARGET_SUCCESS = 0.9


class SeedProcess(Protocol):
    """A seed's training run as the experiment follows it: a local process, or one on a cluster."""

    def poll(self) -> int | None: ...


@runtime_checkable
class PlacedSeed(SeedProcess, Protocol):
    """A seed that ran elsewhere (training/ray_seeds.py): where, and why it ended if it left no code."""

    node: str | None
    failure: str | None


StartSeed = Callable[[TrainConfig, int, Path, bool], SeedProcess]


def run_experiment(
    config: TrainConfig,
    seeds: list[int],
    run_dir: Path,
    workers: int | None = None,
    quiet: bool = True,
    start_seed: StartSeed | None = None,
    capacity: int | None = None,
) -> dict[str, Any]:
    """Train every seed (at most ``workers`` at once, default: ``capacity``, else the number of
    cores) and aggregate. ``start_seed``: how a seed starts (default: a process here)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    workers = max(1, min(workers or capacity or os.cpu_count() or 1, len(seeds)))
    start = start_seed or _start_seed
    pending = list(seeds)
    running: dict[int, SeedProcess] = {}
    started: dict[int, SeedProcess] = {}
    codes: dict[int, int] = {}
    stop_file = run_dir / "STOP"

    def forward_stop(signum: int, _frame: Any) -> None:
        stop_file.touch()

    restore = on_stop_signal(forward_stop, (signal.SIGTERM,))
    try:
        while pending or running:
            while pending and len(running) < workers and not stop_file.exists():
                seed = pending.pop(0)
                running[seed] = started[seed] = start(config, seed, run_dir / f"seed_{seed}", quiet)
            if stop_file.exists():
                pending.clear()
                for seed in running:
                    (run_dir / f"seed_{seed}" / "STOP").touch()
            for seed, process in list(running.items()):
                code = process.poll()
                if code is not None:
                    codes[seed] = code
                    del running[seed]
            time.sleep(0.2)
    finally:
        restore()
    summary = aggregate([run_dir / f"seed_{s}" for s in seeds], run_dir, title=_title(config))
    summary["exit_codes"] = {str(k): v for k, v in sorted(codes.items())}
    placed = {seed: process for seed, process in sorted(started.items()) if isinstance(process, PlacedSeed)}
    if placed:  # which seed ran where, and why one that died did
        summary["nodes"] = {str(seed): process.node for seed, process in placed.items()}
        summary["seed_failures"] = {str(s): p.failure for s, p in placed.items() if p.failure is not None}
    atomic_write_json(run_dir / "aggregate.json", summary)
    return summary


def _title(config: TrainConfig) -> str:
    curriculum = " + curriculum" if config.curriculum else ""
    return f"{config.algo.value.upper()} + HER on {config.env_id}{curriculum} ({config.preset} preset)"


def _start_seed(config: TrainConfig, seed: int, run_dir: Path, quiet: bool) -> subprocess.Popen[bytes]:
    run_dir.mkdir(parents=True, exist_ok=True)
    seed_config = run_dir / "requested_config.yaml"
    seed_config.write_text(yaml.safe_dump(json.loads(config.model_copy(update={"seed": seed}).model_dump_json())))
    # What the service told the job (the live viewer's address) goes to its seeds, from a thread too.
    env = {**job_environ.environ(), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "SCRAPELAB_TORCH_THREADS": "1"}
    log = open(run_dir / "train.log", "wb")  # noqa: SIM115  (the child writes to it; closed with the process)
    return subprocess.Popen(
        [sys.executable, "-m", "scrapelab.cli", "train", "--config", str(seed_config), "--out", str(run_dir)],
        stdout=log,
        stderr=subprocess.STDOUT if quiet else None,
        env=env,
    )


def first_reaching(records: list[dict[str, Any]], target: float = TARGET_SUCCESS) -> dict[str, Any] | None:
    for record in records:
        if record["success_rate"] >= target:
            return record
    return None


def aggregate(seed_dirs: list[Path], run_dir: Path, title: str = "") -> dict[str, Any]:
    """Mean and standard error of success over steps of the seeds' runs (``seed_dirs``), the plot
    and the summary table (written into the experiment's ``run_dir``).

    The curve runs over all stages of a curriculum (as the paper plots it); "steps to 90 %" counts
    evaluations of the final stage only.
    """
    per_seed = {}
    kept: dict[str, dict[str, Any]] = {}
    for seed_dir in seed_dirs:
        records = read_jsonl(seed_dir / "metrics.jsonl")
        evals = [r for r in records if r.get("type") == "eval"]
        if evals:
            per_seed[seed_dir.name] = evals
        finals = [r for r in records if r.get("type") == "final_eval"]
        if finals:
            kept[seed_dir.name] = finals[-1]
    if not per_seed:
        return {"title": title, "seeds": 0, "curve": [], "table": []}
    curve = mean_curve(per_seed)
    table = []
    for name, evals in sorted(per_seed.items()):
        # With a curriculum, 90 % counts on the final task only, not on an easier stage before it.
        final_stage = evals[-1].get("stage")
        on_task = [r for r in evals if r.get("stage") == final_stage]
        hit = first_reaching(on_task)
        table.append(
            {
                "seed": name,
                "final_success": evals[-1]["success_rate"],
                "best_success": max(r["success_rate"] for r in on_task),
                "steps_to_90": hit["steps"] if hit else None,
                "wall_s_to_90": hit["wall_s"] if hit else None,
                "steps": evals[-1]["steps"],
                # The kept policy (the best evaluation's) on fresh episodes, where the run measured it.
                "kept_success": kept[name]["success_rate"] if name in kept else None,
                "kept_episodes": kept[name]["episodes"] if name in kept else None,
            }
        )
    summary = {"title": title, "seeds": len(per_seed), "curve": curve, "table": table}
    _plot(per_seed, curve, run_dir / "curve.png", title)
    atomic_write_text(run_dir / "summary.md", summary_markdown(summary))
    return summary


def mean_curve(per_seed: dict[str, list[dict[str, Any]]], key: str = "success_rate") -> list[dict[str, Any]]:
    """Mean and standard error over seeds of ``key`` at every evaluated step count."""
    grid = sorted({r["steps"] for evals in per_seed.values() for r in evals})
    curve = []
    for step in grid:
        # Each seed's latest evaluation at or before this step (seeds evaluate on the same grid).
        values = []
        for evals in per_seed.values():
            past = [r[key] for r in evals if r["steps"] <= step]
            if past:
                values.append(past[-1])
        mean = float(np.mean(values))
        stderr = float(np.std(values, ddof=1) / math.sqrt(len(values))) if len(values) > 1 else 0.0
        curve.append({"steps": step, "mean": mean, "stderr": stderr, "n": len(values)})
    return curve


def summary_markdown(summary: dict[str, Any]) -> str:
    finals = [row["final_success"] for row in summary["table"]]
    mean = float(np.mean(finals)) if finals else float("nan")
    se = float(np.std(finals, ddof=1) / math.sqrt(len(finals))) if len(finals) > 1 else 0.0
    reached = [row for row in summary["table"] if row["steps_to_90"] is not None]
    kept = [row for row in summary["table"] if row.get("kept_success") is not None]
    header = "| seed | final success | best success | steps to 90 % | wall-clock to 90 % | steps |"
    if kept:
        header += " kept policy on fresh episodes |"
    lines = [
        f"### {summary['title']}",
        "",
        f"Final success {mean:.2f} ± {se:.2f} (mean ± standard error, {len(finals)} seeds); "
        f"{len(reached)}/{len(finals)} seeds reached 90 %.",
        "",
        header,
        "|" + " --- |" * header.count(" |"),
    ]
    if kept:
        lines[3:3] = [
            "",
            f"The policy each seed keeps (its best evaluation's) on fresh episodes: "
            f"{sum(row['kept_success'] >= TARGET_SUCCESS for row in kept)}/{len(kept)} seeds at 90 % or more.",
        ]
    for row in summary["table"]:
        steps = row["steps_to_90"] if row["steps_to_90"] is not None else "not reached"
        wall = f"{row['wall_s_to_90']:.0f} s" if row["wall_s_to_90"] is not None else "not reached"
        cells = [row["seed"], f"{row['final_success']:.2f}", f"{row['best_success']:.2f}", steps, wall, row["steps"]]
        if kept:
            found = row.get("kept_success")
            cells.append("—" if found is None else f"{found:.2f} ({row['kept_episodes']} episodes)")
        lines.append("| " + " | ".join(str(cell) for cell in cells) + " |")
    return "\n".join(lines) + "\n"


def _plot(per_seed: dict[str, list[dict[str, Any]]], curve: list[dict[str, Any]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    for name, evals in sorted(per_seed.items()):
        ax.plot([r["steps"] for r in evals], [r["success_rate"] for r in evals], lw=0.8, alpha=0.35, label=name)
    steps = np.array([c["steps"] for c in curve])
    mean = np.array([c["mean"] for c in curve])
    se = np.array([c["stderr"] for c in curve])
    ax.plot(steps, mean, color="black", lw=2, label="mean")
    ax.fill_between(steps, mean - se, mean + se, color="black", alpha=0.15, label="± standard error")
    _save_success_plot(fig, ax, title, "evaluation success rate", path)


def _save_success_plot(fig: Any, ax: Any, title: str, ylabel: str, path: Path) -> None:
    import matplotlib.pyplot as plt

    ax.set_xlabel("environment steps")
    ax.set_ylabel(ylabel)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(path, lambda tmp: fig.savefig(tmp, format="png"), suffix=".png")
    plt.close(fig)


def compare(experiment_dirs: list[Path], out_png: Path, labels: list[str] | None = None, title: str = "") -> None:
    """Mean ± standard error of several experiments (their ``aggregate.json``) on one plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    for index, directory in enumerate(experiment_dirs):
        data = read_json(Path(directory) / "aggregate.json")
        if not isinstance(data, dict):
            raise FileNotFoundError(
                f"{directory} has no readable aggregate.json: give directories made by `scrapelab train --seeds`"
            )
        curve = data["curve"]
        steps = np.array([c["steps"] for c in curve])
        mean = np.array([c["mean"] for c in curve])
        se = np.array([c["stderr"] for c in curve])
        label = labels[index] if labels else f"{data['title']} ({data['seeds']} seeds)"
        (line,) = ax.plot(steps, mean, lw=2, label=label)
        ax.fill_between(steps, mean - se, mean + se, color=line.get_color(), alpha=0.2)
    _save_success_plot(fig, ax, title, "evaluation success rate (mean ± s.e.)", out_png)
