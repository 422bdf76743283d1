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
    blade_stiffness: Annotated[
        float | None,
        Field(
            ge=50.0,
            le=1.0e6,
            description=(
                "A flexible blade: contact stiffness of the scraper, N/m per contact point (pybullet's "
                "contactStiffness); 700 gives about 5 N per mm pushed against the glass. None: rigid, "
                "as the paper's simulation (the arm then presses about 64 N per mm)."
            ),
        ),
    ] = None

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


class RewardVariant(StrEnum):
    """Which reward the task computes: the paper's (the reproduction default) or it plus a force band."""

    paper = "paper"
    force_band = "force_band"


class ForceBandSpec(_Spec):
    """The force-band term of the ``force_band`` reward variant, in newtons of ``info["force"]``.

    ``R_force = -w_light * clip((min_normal_n - Fn) / min_normal_n, 0, 1)   (only while Fn > 0)
    - w_over * clip((|F| - max_n) / (limit_n - max_n), 0, 1)
    - w_limit * [|F| > limit_n]``, with ``Fn = hypot(Fx, Fy)`` the normal force on the vertical wall
    and ``|F|`` the whole contact force (``|F| >= |Fz|``, so the 20 N |Fz| limit of a scraping run
    is covered with the friction and the floor included). Zero inside the band, never positive,
    bounded below by ``-(w_over + w_limit)`` however hard a peak.

    Why these numbers: chosen from first principles (below), then put to experiment (docs/results.md,
    section (c)): the variants tried beside them did worse (equal weights with less exploration
    slammed the wall at the goal, 79 N; a steeper overshoot ramp, or success counted only within
    20 N, taught the policy never to touch), and with these defaults on a flexible blade all 5 seeds
    learn the skill by 3,000 steps, at 13.8-17.8 N peaks:

    - ``limit_n = 20``: the paper's retreat limit, the scraping run's default ``force_limit_n``.
    - ``max_n = 10``: half the limit. At 25 Hz the position-servoed arm adds about 160 N per unit of
      action into the glass (``NEWTONS_PER_ACTION``), so one moderate step (0.06) adds 10 N; from the
      top of the band one such step still stays under the limit. It is also the controller's press
      cap (``press_force_n``), the force with which today's runs recover all the powder.
    - ``min_normal_n = 2``: several times the 0.3 N the powder model needs to remove powder
      (``powder.contact_threshold``), so step-to-step fluctuation of the contact and a sensor's
      noise of a few tenths of a newton do not drop the blade below it; close to the 3 N with which
      the scripted controller presses.
    - ``w_light = 0.5``: half the no-contact penalty (``R_contact = -1``), so touching lightly is
      better than not touching, and pressing into the band better still: the term never teaches the
      policy to leave the wall.
    - ``w_over = 1``: at the limit, pressing costs as much as losing the wall: a policy gains nothing
      from pressing harder than the band.
    - ``w_limit = 5``: the whole span of the goal term (5 cm from the goal, in centimetres), because on
      the robot a step over the limit ends the pass: no progress towards the goal is worth one.
    """

    min_normal_n: Annotated[
        float, Field(ge=0.0, le=50.0, description="Normal force below which the blade scrapes too lightly, N.")
    ] = 2.0
    max_n: Annotated[float, Field(gt=0.0, le=200.0, description="Contact force above which pressing costs, N.")] = 10.0
    limit_n: Annotated[float, Field(gt=0.0, le=500.0, description="Contact force of the run's force limit, N.")] = 20.0
    w_light: Annotated[float, Field(ge=0.0, le=100.0, description="Weight of a too-light contact.")] = 0.5
    w_over: Annotated[float, Field(ge=0.0, le=100.0, description="Weight of pressing above the band.")] = 1.0
    w_limit: Annotated[float, Field(ge=0.0, le=100.0, description="Penalty of a step above the limit.")] = 5.0

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if not self.min_normal_n < self.max_n < self.limit_n:
            raise ValueError(
                f"the force band must satisfy min_normal_n < max_n < limit_n, got {self.min_normal_n} N, "
                f"{self.max_n} N, {self.limit_n} N"
            )
        return self


class RewardSpec(_Spec):
    """Weights of the paper's reward ``R = R_goal + w0 * R_contact + w1 * R_vial``, and its variant.

    ``R_goal = -||goal - achieved|| / distance_unit``: in a vial, the whole task spans 5 cm and the
    tolerance is 4 mm, so in metres the goal term would be a few hundredths, far below the
    contact penalty's 1 and below the noise of a critic; in centimetres it spans 0..5.

    ``variant="force_band"`` adds :class:`ForceBandSpec`'s term, ``R + R_force``; the default
    ``"paper"`` is the paper's reward, unchanged (``force_band`` is then ignored).

    ``outside_penalty``: ``R_contact`` also while the tip is below the rim outside the glass. The
    paper's ``R_contact`` is due inside the vial only, so a blade lowered beside the vial, on the
    glass's outer face 8 mm from the goal, never pays it and is a local optimum that a seed can keep
    (Experiment II's seed 1, docs/results.md (b)). Off by default: the paper's reward.
    """

    variant: Annotated[
        RewardVariant, Field(description="'paper' (the reproduction) or 'force_band' (adds R_force).")
    ] = RewardVariant.paper
    w0: Annotated[float, Field(ge=0.0, le=100.0, description="Weight of the contact penalty.")] = 1.0
    outside_penalty: Annotated[
        bool, Field(description="Also the contact penalty while the tip is below the rim outside the glass.")
    ] = False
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
    force_band: ForceBandSpec = ForceBandSpec()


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


Radius = Annotated[float, Field(ge=0.006, le=0.05)]
Height = Annotated[float, Field(ge=0.02, le=0.15)]
Friction = Annotated[float, Field(ge=0.0, le=2.0)]
Mass = Annotated[float, Field(gt=0.0, le=1.0)]
Steps = Annotated[int, Field(ge=0, le=10)]
BladeStiffness = Annotated[float, Field(ge=50.0, le=1.0e6)]


def _check_range(name: str, value: tuple[float, float] | None) -> None:
    if value is not None and value[0] > value[1]:
        raise ValueError(f"{name}: low ({value[0]}) is above high ({value[1]}); give the range as [low, high]")


class VialRandomisation(_Spec):
    """What differs from vial to vial, drawn per episode (each off by default: the VialSpec's value).

    Ranges are ``[low, high]``, drawn uniformly. The task builds each episode's actual vial, so the
    goal, the inside test, the contact and the powder all follow it; start regions are given for the
    nominal vial and move with its rim when the height differs.
    """

    inner_radius: Annotated[tuple[Radius, Radius] | None, Field(description="Inner radius range, m.")] = None
    height: Annotated[tuple[Height, Height] | None, Field(description="Height range, m.")] = None
    free_probability: Annotated[
        float | None, Field(ge=0.0, le=1.0, description="Chance that the vial stands free (else in its rack).")
    ] = None
    friction: Annotated[tuple[Friction, Friction] | None, Field(description="Wall friction range.")] = None
    mass: Annotated[tuple[Mass, Mass] | None, Field(description="Vial mass range, kg (matters when free).")] = None
    position_error: Annotated[
        float,
        Field(
            ge=0.0,
            le=0.01,
            description="Largest error of the vial's place per horizontal axis, m: the vial stands off where the "
            "start and the goal assume it is.",
        ),
    ] = 0.0

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        for name in ("inner_radius", "height", "friction", "mass"):
            _check_range(f"randomisation.vial.{name}", getattr(self, name))
        return self

    @property
    def changes_body(self) -> bool:
        """Whether each episode needs a vial body of its own (shape, mass or rack differ)."""
        return any(v is not None for v in (self.inner_radius, self.height, self.free_probability, self.mass))


class ForceSensorRandomisation(_Spec):
    """Errors of the force sensor the policy observes: white noise per step and a bias per episode."""

    noise_std: Annotated[float, Field(ge=0.0, le=10.0, description="Per-axis noise per reading, N (std).")] = 0.0
    bias: Annotated[
        float, Field(ge=0.0, le=20.0, description="Per-axis bias, drawn per episode in [-bias, bias], N.")
    ] = 0.0


class DomainRandomisation(_Spec):
    """Domain randomisation for training: the vial (task), the force sensor and the control latency
    (robot). All off by default: a default env is the same every episode as without it."""

    vial: VialRandomisation = VialRandomisation()
    force_sensor: ForceSensorRandomisation = ForceSensorRandomisation()
    action_delay: Annotated[
        tuple[Steps, Steps] | None,
        Field(description="Range of control latency, steps: an action takes effect this many steps later."),
    ] = None
    blade_stiffness: Annotated[
        tuple[BladeStiffness, BladeStiffness] | None,
        Field(
            description="Range of the blade's contact stiffness, N/m per contact point (how much the scraper "
            "flexes; see scraper.blade_stiffness), drawn per episode."
        ),
    ] = None

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        _check_range("randomisation.action_delay", self.action_delay)
        _check_range("randomisation.blade_stiffness", self.blade_stiffness)
        return self


class TaskSpec(_Spec):
    """Everything that defines one scraping scene, and how it varies from episode to episode."""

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
    randomisation: DomainRandomisation = DomainRandomisation()

    @model_validator(mode="after")
    def _fits(self) -> Self:
        _check_fit(self.vial, self)
        vary = self.randomisation.vial
        radii = vary.inner_radius or (self.vial.inner_radius,)
        heights = vary.height or (self.vial.height,)
        for radius in radii:  # the extremes of the ranges: every vial in between fits if they do
            for height in heights:
                if (radius, height) != (self.vial.inner_radius, self.vial.height):
                    extreme = self.vial.model_copy(update={"inner_radius": radius, "height": height})
                    _check_fit(extreme, self, f"with randomisation.vial at radius {radius} m, height {height} m: ")
        if vary.position_error >= self.reward.distance_threshold:
            raise ValueError(
                f"randomisation.vial.position_error ({vary.position_error} m) must be below the goal tolerance "
                f"reward.distance_threshold ({self.reward.distance_threshold} m), or some episodes cannot succeed"
            )
        return self


def _check_fit(vial: VialSpec, spec: TaskSpec, where: str = "") -> None:
    """The scraper, the powder and the goal fit ``vial``; raises ValueError saying what does not."""
    scraper = spec.scraper
    lo, hi = spec.goal_height
    if not 0.0 <= lo <= hi < vial.height:
        raise ValueError(
            f"{where}goal_height {spec.goal_height} must be ordered and inside the vial (0..{vial.height} m)"
        )
    if spec.powder.z_max > vial.height:
        raise ValueError(f"{where}powder.z_max ({spec.powder.z_max} m) is above the vial's height ({vial.height} m)")
    if scraper.blade_width / 2 + scraper.blade_thickness >= vial.inner_radius:
        raise ValueError(
            f"{where}a {scraper.blade_width * 1000:.1f} mm wide blade does not fit a vial of "
            f"{vial.inner_radius * 1000:.1f} mm inner radius: use a narrower blade or a wider vial"
        )
    if scraper.blade_length < vial.height - lo + 0.005:
        raise ValueError(
            f"{where}scraper.blade_length ({scraper.blade_length} m) is too short to reach the goal at the bottom of a "
            f"{vial.height} m vial with the handle outside it: it needs at least {vial.height - lo + 0.005:.3f} m"
        )
    if scraper.length < vial.height + 0.03:
        raise ValueError(
            f"{where}scraper.length ({scraper.length} m) must exceed the vial height ({vial.height} m) by 3 cm "
            "so that the gripper stays above the rim"
        )


def task_spec(**overrides: Any) -> TaskSpec:
    """Build a TaskSpec from keyword arguments given as models or plain dicts (as gymnasium.make passes)."""
    return TaskSpec.model_validate({k: v.model_dump() if isinstance(v, BaseModel) else v for k, v in overrides.items()})
