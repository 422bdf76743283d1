"""What each job kind takes, validated by the workflows' own pydantic models (bounds included).

Policies are named, never given as paths: ``default`` (the shipped TQC policy), ``scripted``
(scraping only) or ``job:<id>``, the ``policy.zip`` of a finished training job. A path would let a
client make a worker unpickle any file on the machine.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, Field, model_validator

from workflows.scraping.params import ScrapeParams
from workflows.training.assessment import EvaluateParams
from workflows.training.config import (
    DEFAULT_PRESET,
    MAX_STAGES,
    CurriculumStage,
    TrainConfig,
    load_presets,
    paper_curriculum,
    with_preset,
)


class JobKind(StrEnum):
    train = "train"
    scrape = "scrape"
    evaluate = "evaluate"


class TrainParams(TrainConfig):
    """A training job: a TrainConfig (its ``preset`` fills in the hyperparameters not given), and
    ``seeds`` for an experiment (one process per seed, aggregated curves)."""

    preset: Annotated[
        str,
        Field(
            max_length=64,
            description="Hyperparameters (hyperparams.yml).",
            json_schema_extra={"enum": sorted(load_presets())},
        ),
    ] = DEFAULT_PRESET
    # Wider than TrainConfig's on input: "paper" becomes the paper's stages before validation.
    curriculum: Annotated[
        Annotated[list[CurriculumStage], Field(max_length=MAX_STAGES)] | Literal["paper"] | None,
        Field(description="Stages, or 'paper': the paper's two (top of the vial to 90 %, then outside) over steps."),
    ] = None  # type: ignore[assignment]
    seeds: Annotated[list[Annotated[int, Field(ge=0, le=2**31 - 1)]] | None, Field(min_length=1, max_length=32)] = None
    workers: Annotated[int | None, Field(ge=1, le=64, description="Seeds trained at once (default: cores).")] = None

    @model_validator(mode="before")
    @classmethod
    def _apply_preset(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        merged = with_preset(data.get("preset", DEFAULT_PRESET), data)
        if merged.get("curriculum") == "paper":
            steps = merged.get("steps", TrainConfig.model_fields["steps"].default)
            if isinstance(steps, int) and steps >= 1:
                merged["curriculum"] = [stage.model_dump() for stage in paper_curriculum(steps)]
        return merged

    @model_validator(mode="after")
    def _distinct_seeds(self) -> Self:
        if self.seeds is not None and len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must be distinct, got {self.seeds}")
        return self

    def train_config(self) -> TrainConfig:
        return TrainConfig.model_validate(self.model_dump(exclude={"seeds", "workers"}))


PARAMS_MODELS: dict[JobKind, type[BaseModel]] = {
    JobKind.train: TrainParams,
    JobKind.scrape: ScrapeParams,
    JobKind.evaluate: EvaluateParams,
}

# Given a job id, the policy.zip of that finished training job, or an error message.
PolicyLookup = Callable[[str], Path | str]


class PolicyRefError(ValueError):
    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


def validate_params(kind: JobKind, raw: dict[str, Any], lookup: PolicyLookup) -> tuple[dict[str, Any], dict[str, Any]]:
    """(params as given, validated and complete; params for the worker, policies resolved to paths).

    Raises pydantic's ValidationError, or PolicyRefError naming the field.
    """
    params = PARAMS_MODELS[kind].model_validate(raw)
    public = params.model_dump(mode="json", by_alias=True)
    worker = dict(public)
    if kind in (JobKind.scrape, JobKind.evaluate):
        worker["policy"] = _resolve_policy(str(public["policy"]), lookup, scripted_ok=kind is JobKind.scrape)
    return public, worker


def _resolve_policy(value: str, lookup: PolicyLookup, scripted_ok: bool) -> str:
    named = ("default", "scripted") if scripted_ok else ("default",)
    if value in named:
        return value
    if value.startswith("job:"):
        found = lookup(value.removeprefix("job:"))
        if isinstance(found, str):
            raise PolicyRefError("policy", found)
        return str(found)
    choices = ", ".join(f"'{name}'" for name in named)
    raise PolicyRefError("policy", f"policy must be {choices} or 'job:<id of a finished training job>', not {value!r}")
