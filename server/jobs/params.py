"""What each job kind takes, validated by the workflows' own pydantic models (bounds included).

Policies are named, never given as paths: ``default`` or another shipped policy's name
(``workflows/policies``, listed by ``GET /api/policies``), ``scripted`` (scraping only),
``job:<id>``, the ``policy.zip`` of a finished training job, or of an experiment over seeds
``job:<id>/seed:<n>`` (one seed's) and ``job:<id>/best`` (the seed with the best final evaluation).
A path would let a client make a worker unpickle any file on the machine.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from workflows.policies import policy_choices, policy_world
from workflows.scraping.params import ScrapeParams, with_policy_world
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


@dataclass(frozen=True)
class TrainedPolicyRef:
    """``job:<id>``, ``job:<id>/seed:<n>`` or ``job:<id>/best``, parsed."""

    job_id: str
    seed: int | None = None
    best: bool = False

    def __str__(self) -> str:
        return f"job:{self.job_id}" + (f"/seed:{self.seed}" if self.seed is not None else "/best" if self.best else "")


JOB_POLICY = re.compile(r"job:(?P<job>[A-Za-z0-9_-]{1,32})(?:/(?:seed:(?P<seed>-?[0-9]{1,9})|(?P<best>best)))?")
JOB_POLICY_FORMS = "'job:<id>', 'job:<id>/seed:<n>' or 'job:<id>/best' (a finished training job or experiment)"

# Given a reference, the policy.zip of that finished training job (or seed), or an error message.
PolicyLookup = Callable[[TrainedPolicyRef], Path | str]


def parse_job_policy(value: str) -> TrainedPolicyRef | None:
    found = JOB_POLICY.fullmatch(value)
    if found is None:
        return None
    seed = found["seed"]
    return TrainedPolicyRef(found["job"], int(seed) if seed is not None else None, found["best"] is not None)


class PolicyRefError(ValueError):
    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


def validate_params(kind: JobKind, raw: dict[str, Any], lookup: PolicyLookup) -> tuple[dict[str, Any], dict[str, Any]]:
    """(params as given, validated and complete; params for the worker, policies resolved to paths).

    A scraping run's vial, scraper and powder are its policy's where ``raw`` leaves them out
    (deep-merged: ``{"scraper": {"length": 0.17}}`` keeps the policy's blade), so the job's record
    says the scene that runs.

    Raises pydantic's ValidationError, or PolicyRefError naming the field.
    """
    params = PARAMS_MODELS[kind].model_validate(raw)
    policy = None
    if isinstance(params, ScrapeParams | EvaluateParams):
        policy = _resolve_policy(params.policy, lookup, scripted_ok=kind is JobKind.scrape)
    if isinstance(params, ScrapeParams) and policy is not None:
        # The run's scene is its policy's where the client left it out: the job's record says what runs.
        params = with_policy_world(params, policy_world(policy))
    public = params.model_dump(mode="json", by_alias=True)
    worker = dict(public)
    if policy is not None:
        worker["policy"] = policy
    return public, worker


def _resolve_policy(value: str, lookup: PolicyLookup, scripted_ok: bool) -> str:
    named = (*policy_choices(), "scripted") if scripted_ok else tuple(policy_choices())
    if value in named:
        return value
    if value.startswith("job:"):
        ref = parse_job_policy(value)
        if ref is None:
            raise PolicyRefError("policy", f"a training job's policy is named {JOB_POLICY_FORMS}, not {value!r}")
        found = lookup(ref)
        if isinstance(found, str):
            raise PolicyRefError("policy", found)
        return str(found)
    choices = ", ".join(f"'{name}'" for name in named)
    raise PolicyRefError("policy", f"policy must be {choices} or {JOB_POLICY_FORMS}, not {value!r}")
