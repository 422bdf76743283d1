"""Parameters of a scraping run, validated before anything moves.

Every number is finite and every list bounded: the service stores what a client sends.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from enum import StrEnum
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from workflows.envs.config import PowderSpec, ScraperSpec, TaskSpec, VialSpec
from workflows.policies import deep_merge, differences_from
from workflows.robots.interface import PRESS_FORCE_N

MAX_REGIONS = 96
MAX_PASSES = 20
MAX_FAULTS = 64


class RegionSelection(StrEnum):
    all = "all"
    powder = "powder"  # only regions whose wall still holds powder (a stand-in for perception)


class StuckFault(BaseModel):
    """Simulated fault: the scraper jams in the vial during this region and pass (0-based)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    kind: Literal["stuck"] = "stuck"
    region: Annotated[int, Field(ge=0, le=MAX_REGIONS - 1)]
    pass_index: Annotated[int, Field(ge=0, le=MAX_PASSES - 1, alias="pass")]
    after_steps: Annotated[int, Field(ge=0, le=49, description="Control steps into the pass.")] = 8


class ScrapeParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True, allow_inf_nan=False)

    policy: Annotated[
        str, Field(min_length=1, max_length=4096, description="'default' (shipped), 'scripted', or a policy path.")
    ] = "default"
    robot: Annotated[
        str,
        Field(
            min_length=1,
            max_length=64,
            description="'sim' (the built-in simulation) or the name of a robot the service has configured "
            "(GET /api/robots).",
        ),
    ] = "sim"
    vial: VialSpec = VialSpec()
    scraper: ScraperSpec = ScraperSpec()
    powder: PowderSpec = PowderSpec()
    regions: Annotated[int, Field(ge=1, le=MAX_REGIONS, description="Regions of the wall, each 2*pi/regions.")] = 24
    passes: Annotated[int, Field(ge=1, le=MAX_PASSES, description="Passes per region.")] = 5
    force_limit_n: Annotated[
        float,
        Field(
            gt=0.0,
            le=200.0,
            description="|Fz| that cuts a pass, N: the force along the tool (world z, the tool's axis while it "
            "is held vertical, as the paper's flange F/T sensor reads it): the blade's drag, not its press into "
            "the glass.",
        ),
    ] = 20.0
    total_force_limit_n: Annotated[
        float | None,
        Field(
            gt=0.0, le=500.0, description="|F| that cuts a pass, N: bounds the press into the glass (horizontal) too."
        ),
    ] = None
    press_force_n: Annotated[
        float | None,
        Field(
            gt=0.0,
            le=100.0,
            description="Normal force the controller lets the policy press with, N (null: no cap, and the "
            "policy's action reaches the arm as it gave it).",
        ),
    ] = PRESS_FORCE_N
    region_selection: RegionSelection = RegionSelection.all
    powder_threshold: Annotated[
        float, Field(ge=0.0, le=1.0, description="A region is clean below this fraction of its powder left.")
    ] = 0.02
    powder_target: Annotated[
        float,
        Field(
            ge=0.0,
            le=1.0,
            description=(
                "Fraction of the vial's powder (0 to 1) a run should recover. A run that scrapes every "
                "selected region but recovers less still succeeds, with target_met false and a reason that "
                "says how much was left and why."
            ),
        ),
    ] = 0.95
    only_regions: Annotated[
        list[Annotated[int, Field(ge=0, le=MAX_REGIONS - 1)]] | None,
        Field(max_length=MAX_REGIONS, description="Scrape only these regions (distinct, each below regions)."),
    ] = None
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 0
    faults: list[StuckFault] = Field(
        default_factory=list, max_length=MAX_FAULTS, description="Simulated faults, at most one per region and pass."
    )
    stuck_timeout_s: Annotated[
        float, Field(gt=0.0, le=60.0, description="Simulated seconds a retreat may fail before the run asks for help.")
    ] = 1.0
    topple_angle_deg: Annotated[float, Field(gt=0.0, le=90.0)] = 20.0

    @field_validator("only_regions")
    @classmethod
    def _distinct_regions(cls, value: list[int] | None) -> list[int] | None:
        # Refused rather than merged: a region listed twice is a mistake in what the client meant.
        repeated = sorted(region for region, count in Counter(value or []).items() if count > 1)
        if repeated:
            raise ValueError(f"regions {repeated} are given more than once: list each region once")
        return value

    @field_validator("faults")
    @classmethod
    def _one_fault_per_pass(cls, value: list[StuckFault]) -> list[StuckFault]:
        twice = sorted(place for place, count in Counter((f.region, f.pass_index) for f in value).items() if count > 1)
        if twice:
            raise ValueError(f"more than one fault at (region, pass) {twice}: give at most one each")
        return value

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        TaskSpec(vial=self.vial, scraper=self.scraper, powder=self.powder)  # geometry fits together
        for fault in self.faults:
            if fault.region >= self.regions or fault.pass_index >= self.passes:
                raise ValueError(
                    f"fault at region {fault.region}, pass {fault.pass_index} is outside the run "
                    f"({self.regions} regions, {self.passes} passes; both count from 0)"
                )
        for region in self.only_regions or []:
            if region >= self.regions:
                raise ValueError(
                    f"only_regions: region {region} does not exist (regions count from 0 to {self.regions - 1})"
                )
        return self


# What of a policy's world (its manifest's env_kwargs) a scraping run takes: the scene it scrapes.
WORLD_KEYS = ("vial", "scraper", "powder")


def with_policy_world(params: ScrapeParams, world: Mapping[str, Any]) -> ScrapeParams:
    """``params`` in the world its policy learnt in: the policy's vial, scraper and powder, deep-merged
    under what the run's parameters set themselves (a field given wins; one left out is the policy's,
    not the default's). ``scrape``, the service and the worker all apply it; applied twice it changes
    nothing."""
    given = params.model_dump(mode="json", by_alias=True, exclude_unset=True)
    merged = dict(given)
    for key in WORLD_KEYS:
        learnt = world.get(key)
        if isinstance(learnt, Mapping) and learnt:
            merged[key] = deep_merge(learnt, given.get(key) or {})
    return params if merged == given else ScrapeParams.model_validate(merged)


def world_differences(params: ScrapeParams, world: Mapping[str, Any]) -> list[str]:
    """Where the run's scene differs from the one its policy learnt in, one phrase each:
    ``"scraper.blade_stiffness 300 (the policy learnt with 700)"``; empty when it is the same."""
    current = params.model_dump(mode="json", by_alias=True)
    return differences_from({key: world[key] for key in WORLD_KEYS if key in world}, current)
