from __future__ import annotations

from fastapi import APIRouter

from server.api.deps import ViewerDep
from server.api.responses import AUTH
from server.schemas import PolicyPublic
from workflows.policies import DEFAULT_POLICY_NAME, SHIPPED_POLICIES

router = APIRouter(prefix="/policies", tags=["policies"], responses=AUTH)


@router.get("")
def read_policies(_: ViewerDep) -> list[PolicyPublic]:
    """The shipped policies a scraping or evaluation job may name ("default" is the first)."""
    return [
        PolicyPublic(name=p.name, description=p.description, default=p.name == DEFAULT_POLICY_NAME)
        for p in SHIPPED_POLICIES.values()
    ]
