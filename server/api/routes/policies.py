from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from server.api.deps import SessionDep, ViewerDep
from server.api.responses import AUTH
from server.jobs import trained_policies
from server.schemas import PolicyPublic
from workflows.policies import DEFAULT_POLICY_NAME, SHIPPED_POLICIES, policy_world

router = APIRouter(prefix="/policies", tags=["policies"], responses=AUTH)


@router.get("")
def read_policies(
    session: SessionDep,
    _: ViewerDep,
    jobs: Annotated[int, Query(ge=0, le=1000, description="How many of the newest finished training jobs.")] = 100,
) -> list[PolicyPublic]:
    """The policies a scraping or evaluation job may name: the shipped ones ("default" first), then
    those of finished training jobs, newest first (each seed of an experiment, then its best)."""
    shipped = [
        PolicyPublic(
            name=p.name, description=p.description, default=p.name == DEFAULT_POLICY_NAME, world=policy_world(p.path)
        )
        for p in SHIPPED_POLICIES.values()
    ]
    trained = [
        PolicyPublic.model_validate(trained_policies.public_fields(policy, best))
        for policy, best in trained_policies.finished_policies(session, limit=jobs)
    ]
    return shipped + trained
