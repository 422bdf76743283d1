"""An evaluation run: a saved policy on K episodes, on its own geometry or another, recorded."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from workflows import ENV_IDS
from workflows.envs.config import TaskSpec
from workflows.training.artifacts import atomic_write_text
from workflows.training.config import checked_env_kwargs


class EvaluateParams(BaseModel):
    """Every number is finite and every field bounded: the service stores what a client sends."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    policy: Annotated[
        str, Field(min_length=1, max_length=4096, description="'default' (shipped) or the path of a policy.zip.")
    ] = "default"
    episodes: Annotated[int, Field(ge=1, le=1_000)] = 20
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 10_000
    env_id: str | None = Field(default=None, max_length=128, description="Default: the env the policy was trained on.")
    env_kwargs: dict[str, Any] = Field(
        default_factory=dict,
        max_length=len(TaskSpec.model_fields),
        description="vial, scraper, powder, ... over the policy's own (merged).",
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
    from workflows.training.policy import DEFAULT_POLICY

    return DEFAULT_POLICY if policy == "default" else Path(policy)


def run_evaluation(params: EvaluateParams, out_dir: Path | None = None) -> dict[str, Any]:
    """Evaluate; the result (with every episode) also goes to ``out_dir/result.json``."""
    from workflows.training.envs import make_env
    from workflows.training.evaluation import evaluate
    from workflows.training.policy import load_policy

    policy = load_policy(policy_path(params.policy))
    env_kwargs = {**(policy.manifest.get("env_kwargs") or {}), **params.env_kwargs}
    env_id = params.env_id or policy.manifest["env_id"]
    env = make_env(env_id, env_kwargs).env  # the policy scales observations itself
    with contextlib.ExitStack() as stack:
        stack.callback(env.close)
        observer = None
        if out_dir is not None:  # every evaluation job leaves its recording.rrd
            from workflows.telemetry.evaluation_feed import EvaluationFeed
            from workflows.telemetry.job import run_telemetry, scene_params

            name = f"evaluate {Path(out_dir).name}"
            sink = stack.enter_context(run_telemetry(scene_params(env_kwargs), Path(out_dir), name=name))
            observer = EvaluationFeed(sink, params.episodes)
        result = evaluate(policy.for_env(env), env, params.episodes, seed=params.seed, observer=observer)
    record = {"policy": params.policy, "env_id": env_id, "env_kwargs": env_kwargs, **result.as_dict(True)}
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(out_dir) / "result.json", json.dumps(record, indent=2))
    return record
