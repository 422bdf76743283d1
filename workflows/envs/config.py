"""Validated parameters of the scraping scene: vial, scraper, powder, reward and start region.

The same models validate the environment's keyword arguments, the training configs and the job
parameters of the service, so a bad value is refused with the same message everywhere.
All lengths are in metres, in the vial's frame (origin at the centre of the inner floor, z up).
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Annotated, Any, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

Length = Annotated[float, Field(gt=0.0, le=1.0)]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class VialSpec(_Spec):
    """A glass crystallisation vial: a hollow tube with a floor.

    The defaults are a common 20 mL scintillation vial (27.5 mm outer diameter, 61 mm tall).
    """

    inner_radius: Annotated[float, Field(ge=0.006, le=0.05, description="Inner radius of the tube, m.")] = 0.0125
    wall_thickness: Annotated[float, Field(ge=0.0005, le=0.005, description="Glass wall thickness, m.")] = 0.0012
    height: Annotated[float, Field(ge=0.02, le=0.15, description="Height of the tube above its floor, m.")] = 0.060
    floor_thickness: Annotated[float, Field(ge=0.0005, le=0.005)] = 0.0015
    mass: Annotated[float, Field(gt=0.0, le=1.0, description="Mass of the vial, kg (matters when free).")] = 0.015
    in_rack: Annotated[
        bool, Field(description="Held in a rack (cannot move) or standing free on the bench (can topple).")
    ] = True
    segments: Annotated[int, Field(ge=12, le=96, description="Flat wall segments approximating the tube.")] = 32
    friction: Annotated[float, Field(ge=0.0, le=2.0, description="Lateral friction of the glass.")] = 0.4


class ScraperSpec(_Spec):
    """A laboratory scraper: a cylindrical handle held by the gripper and a thin flat blade.

    ``length`` runs from the grasp point between the fingers to the blade tip (the tool centre point).
    """

    length: Annotated[float, Field(ge=0.08, le=0.40, description="Grasp point to blade tip, m.")] = 0.16
    blade_length: Annotated[float, Field(ge=0.02, le=0.30, description="Length of the flat blade, m.")] = 0.075
    blade_width: Annotated[float, Field(ge=0.002, le=0.02, description="Width of the blade, m.")] = 0.006
    blade_thickness: Annotated[float, Field(ge=0.0005, le=0.003, description="Thickness of the blade, m.")] = 0.001
    handle_radius: Annotated[float, Field(ge=0.002, le=0.015)] = 0.005
    mass: Annotated[float, Field(gt=0.0, le=0.5, description="Mass of the scraper, kg.")] = 0.03

    @model_validator(mode="after")
    def _blade_shorter_than_tool(self) -> Self:
        if self.blade_length >= self.length - 0.01:
            raise ValueError(
                f"blade_length ({self.blade_length} m) must be at least 1 cm shorter than the scraper "
                f"length ({self.length} m): the handle needs room between the fingers"
            )
        return self


class PowderProfile(StrEnum):
    full = "full"
    one_side = "one_side"
    patches = "patches"


class PowderSpec(_Spec):
    """Powder on the inner wall, as a map of angular sectors by height bands (fractions 0..1)."""

    profile: PowderProfile = PowderProfile.full
    sectors: Annotated[int, Field(ge=4, le=96, description="Angular sectors around the wall.")] = 24
    bands: Annotated[int, Field(ge=1, le=48, description="Height bands along the wall.")] = 12
    z_min: Annotated[float, Field(ge=0.0, le=0.15, description="Lowest coated height above the floor, m.")] = 0.008
    z_max: Annotated[float, Field(gt=0.0, le=0.15, description="Highest coated height above the floor, m.")] = 0.046
    contact_threshold: Annotated[
        float, Field(gt=0.0, le=20.0, description="Normal force the blade needs to remove powder, N.")
    ] = 0.3
    removal_efficiency: Annotated[
        float, Field(gt=0.0, le=1.0, description="Fraction of a cell's powder one sweep removes.")
    ] = 0.7
    seed: Annotated[int, Field(ge=0, description="Seed of the random patches profile.")] = 0

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.z_min >= self.z_max:
            raise ValueError(f"z_min ({self.z_min} m) must be below z_max ({self.z_max} m)")
        return self


class RewardSpec(_Spec):
    """Weights of the paper's reward ``R = R_goal + w0 * R_contact + w1 * R_vial``.

    ``R_goal = -||goal - achieved|| / distance_unit``: in a vial, the whole task spans 5 cm and the
    tolerance is 4 mm, so in metres the goal term would be a few hundredths, far below the
    contact penalty's 1 and below the noise of a critic; in centimetres it spans 0..5.
    """

    w0: Annotated[float, Field(ge=0.0, le=100.0, description="Weight of the contact penalty.")] = 1.0
    w1: Annotated[float, Field(ge=0.0, le=100.0, description="Weight of the vial-moved penalty.")] = 1.0
    vial_moved_threshold: Annotated[float, Field(gt=0.0, le=0.5, description="m")] = 0.02
    distance_threshold: Annotated[float, Field(gt=0.0, le=0.05, description="Goal tolerance, m.")] = 0.004
    distance_unit: Annotated[
        float,
        Field(
            gt=0.0,
            le=1.0,
            description="R_goal is the distance in this unit, m (0.01: centimetres, so that the goal term is "
            "not drowned by the contact penalty at millimetre tolerances).",
        ),
    ] = 0.01


Vec3 = tuple[float, float, float]


class StartRegion(_Spec):
    """Box of tool-centre-point start positions, relative to the vial's floor centre (world axes).

    ``low == high`` is a fixed start.  A curriculum widens it stage by stage.
    """

    low: Vec3
    high: Vec3

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        for axis, lo, hi in zip("xyz", self.low, self.high, strict=True):
            if lo > hi:
                raise ValueError(f"start region low.{axis} ({lo}) is above high.{axis} ({hi})")
            if not (-0.3 <= lo <= 0.3 and -0.3 <= hi <= 0.3):
                raise ValueError(f"start region {axis} must stay within 0.3 m of the vial")
        return self


# Experiment I: a fixed start at the top of the vial, inside, a few millimetres off the wall.
START_INSIDE_TOP = StartRegion(low=(0.0, 0.006, 0.050), high=(0.0, 0.006, 0.050))
# Experiment II: anywhere in a box above the vial, outside it: the policy must insert first.
START_OUTSIDE = StartRegion(low=(-0.02, -0.02, 0.070), high=(0.02, 0.02, 0.085))


class TaskSpec(_Spec):
    """Everything that defines one scraping scene."""

    vial: VialSpec = VialSpec()
    scraper: ScraperSpec = ScraperSpec()
    powder: PowderSpec = PowderSpec()
    reward: RewardSpec = RewardSpec()
    start: StartRegion = START_INSIDE_TOP
    goal_height: Annotated[tuple[float, float], Field(description="Range of goal heights above the floor, m.")] = (
        0.004,
        0.007,
    )
    region_angle: Annotated[
        float, Field(gt=0.0, le=math.pi, description="Angular width of the wall region in front of the tool, rad.")
    ] = math.pi / 12

    @model_validator(mode="after")
    def _fits(self) -> Self:
        vial, scraper = self.vial, self.scraper
        lo, hi = self.goal_height
        if not 0.0 <= lo <= hi < vial.height:
            raise ValueError(f"goal_height {self.goal_height} must be ordered and inside the vial (0..{vial.height} m)")
        if self.powder.z_max > vial.height:
            raise ValueError(f"powder.z_max ({self.powder.z_max} m) is above the vial's height ({vial.height} m)")
        if scraper.blade_width / 2 + scraper.blade_thickness >= vial.inner_radius:
            raise ValueError(
                f"a {scraper.blade_width * 1000:.1f} mm wide blade does not fit a vial of "
                f"{vial.inner_radius * 1000:.1f} mm inner radius: use a narrower blade or a wider vial"
            )
        if scraper.blade_length < vial.height - lo + 0.005:
            raise ValueError(
                f"scraper.blade_length ({scraper.blade_length} m) is too short to reach the goal at the bottom of a "
                f"{vial.height} m vial with the handle outside it: it needs at least {vial.height - lo + 0.005:.3f} m"
            )
        if scraper.length < vial.height + 0.03:
            raise ValueError(
                f"scraper.length ({scraper.length} m) must exceed the vial height ({vial.height} m) by 3 cm "
                "so that the gripper stays above the rim"
            )
        return self


def task_spec(**overrides: Any) -> TaskSpec:
    """Build a TaskSpec from keyword arguments given as models or plain dicts (as gymnasium.make passes)."""
    return TaskSpec.model_validate({k: v.model_dump() if isinstance(v, BaseModel) else v for k, v in overrides.items()})
