"""A job's metrics, read from the files its worker wrote (the job directory is their record)."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

from server.jobs import channel
from workflows.files import read_json, read_jsonl
from workflows.messages import MetricsMessage, parse_message
from workflows.training.experiment import mean_curve


def job_metrics(kind: str, run_dir: Path, params: dict[str, Any]) -> dict[str, Any]:
    if kind == "train":
        return training_metrics(run_dir, params)
    if kind == "scrape":
        lines, _ = channel.read_messages(run_dir, 0)
        return {"kind": kind, "passes": [m.record for m in _metrics(lines)]}
    found = read_json(run_dir / "result.json")
    result = found if isinstance(found, dict) else {}
    return {"kind": kind, "episodes": result.get("per_episode", []), "success_rate": result.get("success_rate")}


def training_metrics(run_dir: Path, params: dict[str, Any]) -> dict[str, Any]:
    """Per seed: evaluations and stage changes; over seeds: mean and standard error of success and return."""
    seeds = params.get("seeds") or [params.get("seed", 0)]
    dirs = {f"seed_{s}": run_dir / f"seed_{s}" for s in seeds} if params.get("seeds") else {f"seed_{seeds[0]}": run_dir}
    per_seed: dict[str, dict[str, Any]] = {}
    for name, directory in dirs.items():
        records = read_jsonl(directory / "metrics.jsonl")
        progress = read_json(directory / "progress.json")
        per_seed[name] = {
            "evals": [r for r in records if r.get("type") == "eval"],
            "stages": [r for r in records if r.get("type") in ("stage", "stage_end")],
            "progress": progress,
        }
    evals = {name: data["evals"] for name, data in per_seed.items() if data["evals"]}
    return {
        "kind": "train",
        "seeds": per_seed,
        "mean": {
            "success_rate": mean_curve(evals, "success_rate") if evals else [],
            # The paper's success (force not counted), where every evaluation says it (older runs did not).
            "goal_rate": mean_curve(evals, "goal_rate")
            if evals and all("goal_rate" in r for seed in evals.values() for r in seed)
            else [],
            "mean_return": mean_curve(evals, "mean_return") if evals else [],
        },
    }


def _metrics(lines: list[dict[str, Any]]) -> list[MetricsMessage]:
    """The metrics messages among a worker's lines (those this service cannot read are left out:
    the supervisor recorded them as the job's ``unreadable_message`` events)."""
    found = []
    for line in lines:
        if line.get("type") != "metrics":
            continue
        with contextlib.suppress(ValueError):
            msg = parse_message(line)
            if isinstance(msg, MetricsMessage):
                found.append(msg)
    return found
