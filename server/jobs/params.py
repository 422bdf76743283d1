"""What each job kind takes, validated by the workflows' own pydantic models (bounds included).

Policies are named, never given as paths: ``default`` or another shipped policy's name
(``workflows/policies``, listed by ``GET /api/policies``), ``scripted`` (scraping only) or
``job:<id>``, the ``policy.zip`` of a finished training job. A path would let a
client make a worker unpickle any file on the machine.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from workflows.policies import policy_choices
from workflows.scraping.params import ScrapeParams
from workflows.training.config import TrainParams
from workflows.training.evaluation import EvaluateParams


class JobKind(StrEnum):
    train = "train"
    scrape = "scrape"
    evaluate = "evaluate"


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
    named = (*policy_choices(), "scripted") if scripted_ok else tuple(policy_choices())
    if value in named:
        return value
    if value.startswith("job:"):
        found = lookup(value.removeprefix("job:"))
        if isinstance(found, str):
            raise PolicyRefError("policy", found)
        return str(found)
    choices = ", ".join(f"'{name}'" for name in named)
    raise PolicyRefError("policy", f"policy must be {choices} or 'job:<id of a finished training job>', not {value!r}")
