"""The policies training jobs made, as evaluations and scraping runs name them (server/jobs/params.py):
``job:<id>`` (a single training run's ``policy.zip``), ``job:<id>/seed:<n>`` (one seed of an
experiment, ``seed_<n>/policy.zip``) and ``job:<id>/best`` (the experiment's seed with the best
final evaluation). A reference that names nothing usable is answered with what it could name."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.jobs.params import JobKind, TrainedPolicyRef
from server.jobs.states import TERMINAL, JobState
from server.models import Job
from workflows.files import read_jsonl
from workflows.policies import policy_world

POLICY_FILE = "policy.zip"


@dataclass(frozen=True)
class TrainedPolicy:
    """One policy a finished training job offers."""

    ref: TrainedPolicyRef
    path: Path
    job: Job
    seed: int | None
    final_success: float | None  # its success rate (0..1), if it was evaluated (see _final_success)
    fresh_episodes: int | None = None  # the episodes of the kept policy's own evaluation, where measured

    @property
    def name(self) -> str:
        return str(self.ref)


def seeds_of(job: Job) -> list[int] | None:
    """An experiment's seeds, in the order given; None for a single training run."""
    seeds = job.params.get("seeds")
    return [int(seed) for seed in seeds] if seeds else None


def _final_success(job: Job, seed: int | None) -> tuple[float | None, int | None]:
    """The seed's success rate and, where it is the kept policy's own on fresh episodes (what the file
    itself does: eval.final_episodes), their number; else the last evaluation's and None. From the
    experiment's table, else the run's metrics."""
    name = f"seed_{seed}" if seed is not None else None
    for row in (job.result or {}).get("table") or []:
        if name is None or row.get("seed") != name:
            continue
        if row.get("kept_success") is not None:
            return float(row["kept_success"]), row.get("kept_episodes")
        if row.get("final_success") is not None:
            return float(row["final_success"]), None
    records = read_jsonl(Path(job.run_dir) / (name or ".") / "metrics.jsonl")
    kept = [record for record in records if record.get("type") == "final_eval"]
    if kept:
        return float(kept[-1]["success_rate"]), kept[-1].get("episodes")
    if name is None and (job.result or {}).get("final_success") is not None:
        return float(job.result["final_success"]), None  # type: ignore[index]
    evals = [record for record in records if record.get("type") == "eval"]
    return (float(evals[-1]["success_rate"]), None) if evals else (None, None)


def _seed_policies(job: Job, seeds: list[int]) -> list[TrainedPolicy]:
    found = []
    for seed in seeds:
        path = Path(job.run_dir) / f"seed_{seed}" / POLICY_FILE
        if path.is_file():
            found.append(TrainedPolicy(TrainedPolicyRef(job.id, seed), path, job, seed, *_final_success(job, seed)))
    return found


def best_of(seeds: Sequence[TrainedPolicy]) -> TrainedPolicy | None:
    """The seed with the best final evaluation; of equals, the first given (an unevaluated one last)."""
    if not seeds:
        return None
    return max(seeds, key=lambda policy: policy.final_success if policy.final_success is not None else -1.0)


def resolve(session: Session, ref: TrainedPolicyRef) -> Path | str:
    """The policy file ``ref`` names, or what is wrong with it and what could be named instead."""
    job = session.get(Job, ref.job_id)
    if job is None or job.kind != JobKind.train.value:
        return f"no training job {ref.job_id!r}: use the id of a finished training job (GET /api/policies lists them)"
    ended = JobState(job.state) in TERMINAL
    seeds = seeds_of(job)
    if seeds is None:
        path = Path(job.run_dir) / POLICY_FILE
        if ref.seed is not None and ref.seed != job.params.get("seed", 0):
            return f"training job {job.id} trained one seed ({job.params.get('seed', 0)}): name it 'job:{job.id}'"
        if not path.is_file():
            return f"training job {job.id} has no policy.zip yet (state {job.state})"
        return path
    ready = _seed_policies(job, seeds)
    names = ", ".join(f"'{policy.name}'" for policy in ready)
    offer = f"name one of {names}" + (f" or 'job:{job.id}/best'" if ended else "") if ready else ""
    if ref.seed is None and not ref.best:
        listing = ", ".join(map(str, seeds))
        return f"job {job.id} is an experiment over seeds {listing}: " + (
            offer if ready else f"none of its seeds has a policy yet (state {job.state})"
        )
    if ref.best:
        if not ended:
            waiting = f"; meanwhile {offer}" if ready else ""
            return f"job {job.id} is {job.state}: its best seed is known once it has finished{waiting}"
        best = best_of(ready)
        if best is None:
            return f"job {job.id} ({job.state}) left no seed's policy.zip: no best seed to use"
        return best.path
    if ref.seed not in seeds:
        return f"job {job.id} has no seed {ref.seed}: its seeds are {', '.join(map(str, seeds))}" + (
            f"; {offer}" if ready else ""
        )
    chosen = next((policy for policy in ready if policy.seed == ref.seed), None)
    if chosen is None:
        still = "is still training" if not ended else f"left no policy.zip (the job {job.state})"
        return f"seed {ref.seed} of job {job.id} {still}" + (f"; {offer}" if ready else "")
    return chosen.path


def finished_policies(session: Session, limit: int = 100) -> list[tuple[TrainedPolicy, bool]]:
    """Every policy of the ``limit`` newest succeeded training jobs: each seed of an experiment then
    its best (flagged True), or a single run's; newest job first."""
    query = (
        select(Job)
        .where(Job.kind == JobKind.train.value, Job.state == JobState.succeeded.value)
        .order_by(Job.created_at.desc(), Job.id)
        .limit(limit)
    )
    found: list[tuple[TrainedPolicy, bool]] = []
    for job in session.scalars(query):
        seeds = seeds_of(job)
        if seeds is None:
            path = Path(job.run_dir) / POLICY_FILE
            if path.is_file():
                found.append(
                    (TrainedPolicy(TrainedPolicyRef(job.id), path, job, None, *_final_success(job, None)), False)
                )
            continue
        ready = _seed_policies(job, seeds)
        found += [(policy, False) for policy in ready]
        best = best_of(ready)
        if best is not None:
            found.append(
                (
                    TrainedPolicy(
                        TrainedPolicyRef(job.id, best=True),
                        best.path,
                        job,
                        best.seed,
                        best.final_success,
                        best.fresh_episodes,
                    ),
                    True,
                )
            )
    return found


def describe(policy: TrainedPolicy, best: bool) -> str:
    job = policy.job
    label = f"{job.name!r} ({job.id})" if job.name else f"training job {job.id}"
    algo = str(job.params.get("algo", "")).upper()
    if policy.final_success is None:
        success = "not evaluated"
    elif policy.fresh_episodes:
        success = f"success {policy.final_success:.0%} on {policy.fresh_episodes} fresh episodes"
    else:
        success = f"final success {policy.final_success:.0%}"
    if best:
        return f"the best seed ({policy.seed}) of experiment {label}, {algo}: {success}"
    if policy.seed is not None:
        return f"seed {policy.seed} of experiment {label}, {algo}: {success}"
    return f"{label}, {algo}: {success}"


def public_fields(policy: TrainedPolicy, best: bool) -> dict[str, Any]:
    return {
        "name": policy.name,
        "description": describe(policy, best),
        "default": False,
        "source": "training",
        "job_id": policy.job.id,
        "job_name": policy.job.name,
        "seed": policy.seed,
        "best": best,
        "final_success": policy.final_success,
        "world": policy_world(policy.path),
    }
