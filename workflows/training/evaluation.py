"""The evaluation of a policy: K episodes with the deterministic policy, success rate and mean return.

Force counts: an episode over a force limit (peak |Fz| or |F|) is not a success. ``success_rate`` is
the share that reached the goal within the limits; ``goal_rate`` the paper's criterion (the goal
reached in contact, force not counted); ``over_fz_limit`` and ``over_limit`` the share over each.

:func:`evaluate` is the episode loop (the trainer's periodic evaluations use it too);
:func:`run_evaluation` is an evaluation run, a saved policy on its own geometry or another, as an
evaluation job or ``scrapelab evaluate`` runs it.

What watches the episodes (a recording, a live view) is given, never chosen here: an
:class:`EpisodeObserver`, or an :data:`ObserveEvaluation` that opens one for the length of a run.
The edges (``workflows/jobs.py``, the CLI) wire telemetry's in.

Importing this module loads neither gymnasium nor torch: the web process validates
:class:`EvaluateParams` with it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from workflows import ENV_IDS
from workflows.envs.config import TaskSpec
from workflows.files import atomic_write_json
from workflows.policies import deep_merge, differences_from, resolve_policy_path
from workflows.protocols import Policy
from workflows.training.config import checked_env_kwargs

if TYPE_CHECKING:
    import gymnasium as gym


class EpisodeObserver(Protocol):
    """Watches evaluation episodes as they run (telemetry's: ``workflows.telemetry.EvaluationFeed``)."""

    def on_reset(self, env: gym.Env, episode: int, seed: int) -> None: ...

    def on_step(self, env: gym.Env, reward: float, info: dict[str, Any]) -> None: ...

    def on_episode_end(self, env: gym.Env, result: dict[str, Any]) -> None: ...


FORCE_LIMIT_N = 20.0  # the paper's |Fz| limit, a scraping run's default force_limit_n
TOTAL_FORCE_LIMIT_N = 20.0  # |F|: the force on the glass in any direction, counted against the same 20 N

ObserveEvaluation = Callable[[dict[str, Any], int], AbstractContextManager[EpisodeObserver]]
"""Opens what watches a run's evaluation episodes, given the environment's ``env_kwargs`` (its
vial, scraper and powder: the scene to show) and the episodes per evaluation; closed (a recording
finished) when the run ends."""


@dataclass
class EvalResult:
    """What K episodes of a policy did. An episode over a force limit is not a success:
    ``success_rate`` counts the episodes that reached the goal within both limits; ``goal_rate`` those
    that reached it whatever the force (the paper's criterion: the goal reached in contact)."""

    success_rate: float  # reached the goal with peak |Fz| and |F| within their limits
    mean_return: float
    mean_length: float
    episodes: int
    goal_rate: float = 0.0  # reached the goal, force not counted (the paper's success)
    peak_force_n: float = 0.0  # the highest |F| of any episode, N
    peak_fz_n: float = 0.0  # the highest |Fz| of any episode, N
    over_limit: float = 0.0  # fraction of episodes whose peak |F| was above total_force_limit_n
    over_fz_limit: float = 0.0  # fraction of episodes whose peak |Fz| was above force_limit_n
    force_limit_n: float = FORCE_LIMIT_N
    total_force_limit_n: float = TOTAL_FORCE_LIMIT_N
    per_episode: list[dict[str, Any]] = field(default_factory=list)

    def as_dict(self, with_episodes: bool = False) -> dict[str, Any]:
        data = asdict(self)
        if not with_episodes:
            data.pop("per_episode")
        return data


def evaluate(
    policy: Policy,
    env: gym.Env,
    episodes: int,
    seed: int = 10_000,
    observer: EpisodeObserver | None = None,
    force_limit_n: float = FORCE_LIMIT_N,
    total_force_limit_n: float = TOTAL_FORCE_LIMIT_N,
) -> EvalResult:
    """Run ``episodes`` episodes with seeds ``seed, seed+1, ...`` (the same set at every evaluation).
    An episode whose peak |Fz| exceeds ``force_limit_n`` or whose peak |F| exceeds
    ``total_force_limit_n`` is not a success, whether or not it reached the goal."""
    per_episode = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        if observer is not None:
            observer.on_reset(env, episode, seed + episode)
        total, length, done = 0.0, 0, False
        peak_force = peak_fz = peak_tilt = 0.0
        info: dict[str, Any] = {}
        while not done:
            action, _ = policy.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            length += 1
            done = terminated or truncated
            if "force" in info:
                force = np.asarray(info["force"], dtype=float)
                peak_force = max(peak_force, float(np.linalg.norm(force)))
                peak_fz = max(peak_fz, abs(float(force[2])))
            peak_tilt = max(peak_tilt, float(info.get("vial_tilt", 0.0)))
            if observer is not None:
                observer.on_step(env, float(reward), info)
        reached = bool(info.get("is_success", False))
        within = peak_fz <= force_limit_n and peak_force <= total_force_limit_n
        per_episode.append(
            {
                "seed": seed + episode,
                "success": reached and within,
                "reached_goal": reached,
                "within_limits": within,
                "return": total,
                "length": length,
                "powder_removed": 1.0 - float(info.get("powder_remaining", 1.0)),
                "peak_force_n": round(peak_force, 3),  # |F| of the true contact force, N
                "peak_fz_n": round(peak_fz, 3),
                "peak_tilt_deg": round(float(np.degrees(peak_tilt)), 3),
            }
        )
        if observer is not None:
            observer.on_episode_end(env, per_episode[-1])
    return EvalResult(
        success_rate=float(np.mean([e["success"] for e in per_episode])),
        mean_return=float(np.mean([e["return"] for e in per_episode])),
        mean_length=float(np.mean([e["length"] for e in per_episode])),
        episodes=episodes,
        goal_rate=float(np.mean([e["reached_goal"] for e in per_episode])),
        peak_force_n=max(e["peak_force_n"] for e in per_episode),
        peak_fz_n=max(e["peak_fz_n"] for e in per_episode),
        over_limit=float(np.mean([e["peak_force_n"] > total_force_limit_n for e in per_episode])),
        over_fz_limit=float(np.mean([e["peak_fz_n"] > force_limit_n for e in per_episode])),
        force_limit_n=force_limit_n,
        total_force_limit_n=total_force_limit_n,
        per_episode=per_episode,
    )


# -- an evaluation run --------------------------------------------------------------------------
class EvaluateParams(BaseModel):
    """Every number is finite and every field bounded: the service stores what a client sends."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    policy: Annotated[
        str,
        Field(
            min_length=1,
            max_length=4096,
            description="'default' or another shipped policy's name (workflows/policies), or the path of a policy.zip.",
        ),
    ] = "default"
    episodes: Annotated[int, Field(ge=1, le=1_000)] = 20
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 10_000
    env_id: str | None = Field(default=None, max_length=128, description="Default: the env the policy was trained on.")
    force_limit_n: Annotated[
        float, Field(gt=0.0, le=200.0, description="|Fz| over which an episode is not a success, N (the paper's 20 N).")
    ] = FORCE_LIMIT_N
    total_force_limit_n: Annotated[
        float, Field(gt=0.0, le=500.0, description="|F| over which an episode is not a success, N.")
    ] = TOTAL_FORCE_LIMIT_N
    env_kwargs: dict[str, Any] = Field(
        default_factory=dict,
        max_length=len(TaskSpec.model_fields),
        description="vial, scraper, powder, ... over the policy's own (deep-merged: a field left out is the policy's).",
    )

    @field_validator("env_id")
    @classmethod
    def _known_env(cls, value: str | None) -> str | None:
        if value is not None and value not in ENV_IDS:
            raise ValueError(f"unknown env_id {value!r}: use one of {', '.join(ENV_IDS)}")
        return value

    @field_validator("env_kwargs")
    @classmethod
    def _valid_env_kwargs(cls, value: dict[str, Any]) -> dict[str, Any]:
        return checked_env_kwargs(value)


def policy_path(policy: str) -> Path:
    return resolve_policy_path(policy)


def run_evaluation(
    params: EvaluateParams, run_dir: Path | None = None, observe: ObserveEvaluation | None = None
) -> dict[str, Any]:
    """Evaluate; the result (with every episode) also goes to ``run_dir/result.json``. ``observe``
    watches the episodes (the edge's: a job's ``recording.rrd`` and live views); the result is the
    same without it."""
    from workflows.training.envs import make_env
    from workflows.training.policy import load_policy

    policy = load_policy(policy_path(params.policy))
    # The policy's world, deep-merged under what the evaluation sets: a scraper given without its blade
    # keeps the policy's blade. Where it sets otherwise, the result says where (``world_differences``).
    learnt = policy.manifest.get("env_kwargs") or {}
    env_kwargs = deep_merge(learnt, params.env_kwargs)
    env_id = params.env_id or policy.manifest["env_id"]
    env = make_env(env_id, env_kwargs).env  # the policy scales observations itself
    with contextlib.ExitStack() as stack:
        stack.callback(env.close)
        observer = stack.enter_context(observe(env_kwargs, params.episodes)) if observe is not None else None
        result = evaluate(
            policy.for_env(env),
            env,
            params.episodes,
            seed=params.seed,
            observer=observer,
            force_limit_n=params.force_limit_n,
            total_force_limit_n=params.total_force_limit_n,
        )
    record = {
        "policy": params.policy,
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "world_differences": differences_from(learnt, env_kwargs),
        **result.as_dict(True),
    }
    if run_dir is not None:
        atomic_write_json(Path(run_dir) / "result.json", record)
    return record
