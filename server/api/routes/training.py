from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from workflows.training.config import CurriculumStage, paper_curriculum

router = APIRouter(prefix="/curricula", tags=["training"])


@router.get("/paper")
async def read_paper_curriculum(steps: Annotated[int, Query(ge=2, le=100_000_000)] = 50_000) -> list[CurriculumStage]:
    """The paper's curriculum over ``steps``: the top of the vial to 90 % success or half the budget, then outside."""
    return paper_curriculum(steps)
