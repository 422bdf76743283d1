"""Parameters of a scraping run, validated before anything moves."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from workflows.envs.config import PowderSpec, ScraperSpec, TaskSpec, VialSpec


class RegionSelection(StrEnum):
    all = "all"
    powder = "powder"  # only regions whose wall still holds powder (a stand-in for perception)


class StuckFault(BaseModel):
    """Simulated fault: the scraper jams in the vial during this region and pass (0-based)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["stuck"] = "stuck"
    region: Annotated[int, Field(ge=0)]
    pass_index: Annotated[int, Field(ge=0, alias="pass")]
    after_steps: Annotated[int, Field(ge=0, le=49, description="Control steps into the pass.")] = 8


class ScrapeParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    policy: Annotated[str, Field(min_length=1, description="'default' (shipped), 'scripted', or a policy path.")] = (
        "default"
    )
    vial: VialSpec = VialSpec()
    scraper: ScraperSpec = ScraperSpec()
    powder: PowderSpec = PowderSpec()
    regions: Annotated[int, Field(ge=1, le=96, description="Regions of the wall, each 2*pi/regions.")] = 24
    passes: Annotated[int, Field(ge=1, le=20, description="Passes per region.")] = 5
    force_limit_n: Annotated[float, Field(gt=0.0, le=200.0, description="|Fz| that cuts a pass, N.")] = 20.0
    total_force_limit_n: Annotated[float | None, Field(gt=0.0, le=500.0, description="|F| that cuts a pass, N.")] = None
    press_force_n: Annotated[
        float | None,
        Field(
            gt=0.0, le=100.0, description="Normal force the controller lets the policy press with, N (null: no cap)."
        ),
    ] = 10.0
    region_selection: RegionSelection = RegionSelection.all
    powder_threshold: Annotated[
        float, Field(ge=0.0, le=1.0, description="A region is clean below this fraction of its powder left.")
    ] = 0.02
    only_regions: list[Annotated[int, Field(ge=0)]] | None = None
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 0
    faults: list[StuckFault] = Field(default_factory=list)
    stuck_timeout_s: Annotated[
        float, Field(gt=0.0, le=60.0, description="Simulated seconds a retreat may fail before the run asks for help.")
    ] = 1.0
    topple_angle_deg: Annotated[float, Field(gt=0.0, le=90.0)] = 20.0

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
