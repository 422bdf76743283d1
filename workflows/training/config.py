"""Validated training configuration: algorithm, hyperparameters (presets), curriculum and evaluation.

Hyperparameter files follow rl-baselines3-zoo's layout: a YAML mapping from a name (a preset, or an
env id) to hyperparameters. ``workflows/training/hyperparams.yml`` holds the presets ``paper`` (the
table in the paper), ``cpu`` (tuned for a 2-core machine without GPU) and ``cpu_force_band`` (``cpu``
with the force-band reward variant, :class:`~workflows.envs.config.ForceBandSpec`). A preset may
set ``env_kwargs`` too; a run's own ``env_kwargs`` are merged over them field by field.

A training job's parameters (:class:`TrainParams`) are a TrainConfig with its seeds. Every number is
finite and every list bounded: the service stores what a client sends.
"""

from __future__ import annotations

import math
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, Literal, Self

import yaml
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from workflows import ENV_IDS
from workflows.envs.config import START_INSIDE_TOP, START_OUTSIDE, RewardSpec, StartRegion, TaskSpec, task_spec

HYPERPARAMS_FILE = Path(__file__).with_name("hyperparams.yml")
MAX_STEPS = 100_000_000
MAX_STAGES = 16
DEFAULT_PRESET = "cpu"


class Algo(StrEnum):
    tqc = "tqc"
    sac = "sac"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Hyperparams(_Model):
    """What the algorithm is built with (stable-baselines3 / sb3-contrib names)."""

    learning_rate: Annotated[float, Field(gt=0.0, le=1.0)] = 1e-3
    buffer_size: Annotated[int, Field(ge=1_000, le=10_000_000)] = 10_000
    batch_size: Annotated[int, Field(ge=1, le=65_536)] = 2048
    gamma: Annotated[float, Field(gt=0.0, le=1.0)] = 0.95
    tau: Annotated[float, Field(gt=0.0, le=1.0)] = 0.05
    learning_starts: Annotated[int, Field(ge=0, le=MAX_STEPS)] = 1_000
    train_freq: Annotated[int, Field(ge=1, le=1_000_000)] = 1
    gradient_steps: Annotated[int, Field(ge=-1, le=10_000)] = 1
    net_arch: Annotated[list[Annotated[int, Field(ge=1, le=4096)]], Field(min_length=1, max_length=8)] = [
        512,
        512,
        512,
    ]
    activation: Literal["relu", "tanh", "elu"] = "relu"
    n_sampled_goal: Annotated[int, Field(ge=0, le=16)] = 4
    goal_selection_strategy: Literal["future", "final", "episode"] = "future"
    ent_coef: Annotated[str, Field(max_length=32)] | float = "auto"
    target_entropy: (
        Annotated[
            float,
            Field(
                ge=-100.0,
                le=0.0,
                description="Entropy the automatic ent_coef aims at; 'auto' is -(action dimensions). Lower: less "
                "exploration noise (finer force control).",
            ),
        ]
        | Literal["auto"]
    ) = "auto"
    # TQC only
    n_quantiles: Annotated[int, Field(ge=1, le=100)] = 25
    top_quantiles_to_drop_per_net: Annotated[int, Field(ge=0, le=100)] = 2
    n_critics: Annotated[int, Field(ge=1, le=10)] = 2

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if self.top_quantiles_to_drop_per_net >= self.n_quantiles:
            raise ValueError(
                f"top_quantiles_to_drop_per_net ({self.top_quantiles_to_drop_per_net}) must be below "
                f"n_quantiles ({self.n_quantiles})"
            )
        if isinstance(self.ent_coef, str) and not self.ent_coef.startswith("auto"):
            raise ValueError(f"ent_coef must be a number or 'auto' / 'auto_<init>', not {self.ent_coef!r}")
        return self


class CurriculumStage(_Model):
    """One stage: where episodes start, and when to move on."""

    name: Annotated[str, Field(min_length=1, max_length=64)]
    start: StartRegion
    max_steps: Annotated[int, Field(ge=1, le=MAX_STEPS, description="Step budget of the stage.")]
    promote_at: Annotated[
        float | None,
        Field(
            ge=0.0,
            le=1.0,
            description="Evaluation goal rate (the paper's success: the goal reached in contact, force not "
            "counted) that ends the stage early.",
        ),
    ] = None
    reward: Annotated[
        RewardSpec | None,
        Field(
            description="The stage's reward (default: the run's env_kwargs.reward), e.g. the paper's to learn "
            "contact first, then the force band."
        ),
    ] = None
    learning_rate: Annotated[
        float | None,
        Field(gt=0.0, le=1.0, description="The stage's learning rate at its start (default: the run's)."),
    ] = None
    learning_rate_end: Annotated[
        float | None,
        Field(
            gt=0.0,
            le=1.0,
            description="Decay the learning rate linearly to this by the end of the stage's budget (a final "
            "stage that settles instead of forgetting what it learnt).",
        ),
    ] = None


class EvalConfig(_Model):
    every: Annotated[int, Field(ge=1, le=MAX_STEPS, description="Evaluate every this many environment steps.")] = 2_000
    episodes: Annotated[int, Field(ge=1, le=1_000, description="Episodes per evaluation.")] = 20
    final_episodes: Annotated[
        int,
        Field(
            ge=0,
            le=1_000,
            description="When training ends, evaluate the policy it keeps (policy.zip, the best evaluation's) on "
            "this many fresh episodes: their seeds start at 50,000, never those of the evaluations that chose it, "
            "so the figure is not flattered by the choice. 0: none.",
        ),
    ] = 0


class TrainConfig(_Model):
    """One training run. Without ``curriculum`` it is a single stage of ``steps`` on the env's own start."""

    algo: Algo = Algo.tqc
    env_id: Annotated[str, Field(max_length=128, json_schema_extra={"enum": list(ENV_IDS)})] = ENV_IDS[0]
    env_kwargs: dict[str, Any] = Field(
        default_factory=dict,
        max_length=len(TaskSpec.model_fields),
        description="vial, scraper, powder, reward (its variant), randomisation, ...",
    )
    preset: Annotated[str, Field(max_length=64)] = DEFAULT_PRESET
    hyperparams: Hyperparams = Field(default_factory=Hyperparams)
    steps: Annotated[int, Field(ge=1, le=MAX_STEPS)] = 50_000
    curriculum: Annotated[list[CurriculumStage] | None, Field(max_length=MAX_STAGES)] = None
    eval: EvalConfig = Field(default_factory=EvalConfig)
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 0
    device: Annotated[str, Field(max_length=32)] = "auto"
    checkpoint_every: Annotated[int, Field(ge=1, le=MAX_STEPS)] = 5_000

    @field_validator("env_id")
    @classmethod
    def _known_env(cls, value: str) -> str:
        if value not in ENV_IDS:
            raise ValueError(f"unknown env_id {value!r}: use one of {', '.join(ENV_IDS)}")
        return value

    @field_validator("env_kwargs")
    @classmethod
    def _valid_env_kwargs(cls, value: dict[str, Any]) -> dict[str, Any]:
        if "start" in value:
            raise ValueError("set the start region through the curriculum stages, not env_kwargs.start")
        return checked_env_kwargs(value)

    @field_validator("device")
    @classmethod
    def _valid_device(cls, value: str) -> str:
        if value not in {"auto", "cpu", "cuda"} and not value.startswith("cuda:"):
            raise ValueError(f"device must be auto, cpu, cuda or cuda:N, not {value!r}")
        return value

    def stages(self) -> list[CurriculumStage]:
        """The stages to run: the curriculum, or one stage on the env's default start."""
        if self.curriculum:
            return self.curriculum
        start = START_OUTSIDE if self.env_id.endswith("InsertScrape-v0") else START_INSIDE_TOP
        return [CurriculumStage(name="main", start=start, max_steps=self.steps)]

    @property
    def total_steps(self) -> int:
        return sum(stage.max_steps for stage in self.stages())


def checked_env_kwargs(value: dict[str, Any]) -> dict[str, Any]:
    """``env_kwargs`` validated as a TaskSpec, as the fields given (numbers parsed): what is kept is
    what the environment will be built with, never the client's own text of it.

    Raises ValueError naming the field: a non-finite number, or what TaskSpec refuses.
    """
    where = _non_finite(value, "env_kwargs")
    if where is not None:
        raise ValueError(f"{where}: Input should be a finite number")
    return task_spec(**value).model_dump(mode="json", exclude_unset=True)


def _non_finite(value: Any, path: str) -> str | None:
    """The path of the first NaN or infinity in ``value`` (dicts, lists, tuples), or None."""
    if isinstance(value, float) and not math.isfinite(value):
        return path
    if isinstance(value, dict):
        items: Any = value.items()
    elif isinstance(value, list | tuple):
        items = enumerate(value)
    else:
        return None
    for key, item in items:
        found = _non_finite(item, f"{path}.{key}")
        if found is not None:
            return found
    return None


def paper_curriculum(steps: int, promote_at: float = 0.9) -> list[CurriculumStage]:
    """The paper's curriculum: one intermediate task starting at the top of the vial (inside),
    promoted at ``promote_at`` evaluation success or after half the budget, then starts outside."""
    first = max(steps // 2, 1)
    return [
        CurriculumStage(name="top_of_vial", start=START_INSIDE_TOP, max_steps=first, promote_at=promote_at),
        CurriculumStage(name="outside", start=START_OUTSIDE, max_steps=max(steps - first, 1)),
    ]


def load_presets(path: Path = HYPERPARAMS_FILE) -> dict[str, dict[str, Any]]:
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of preset names to hyperparameters")
    return data


def build_config(
    preset: str = DEFAULT_PRESET,
    overrides: dict[str, Any] | None = None,
    hyperparams_file: Path | None = None,
) -> TrainConfig:
    """A TrainConfig from a preset of the hyperparameter file, with fields overridden (validated)."""
    return TrainConfig.model_validate(with_preset(preset, overrides or {}, hyperparams_file))


def with_preset(preset: str, overrides: dict[str, Any], hyperparams_file: Path | None = None) -> dict[str, Any]:
    """The preset's fields under ``overrides`` (hyperparameters merged one by one), not yet validated."""
    presets = load_presets(hyperparams_file or HYPERPARAMS_FILE)
    if preset not in presets:
        raise ValueError(f"unknown preset {preset!r}: use one of {', '.join(sorted(presets))}")
    entry = dict(presets[preset])
    overrides = dict(overrides)
    hyper = {**entry.pop("hyperparams", {}), **(overrides.pop("hyperparams", None) or {})}
    merged = {**entry, **overrides, "preset": preset, "hyperparams": hyper}
    preset_env = entry.get("env_kwargs")
    if isinstance(preset_env, dict) and isinstance(overrides.get("env_kwargs"), dict):
        # A preset's env_kwargs (its reward variant, say) stay unless a field overrides them.
        merged["env_kwargs"] = _deep_merged(preset_env, overrides["env_kwargs"])
    return merged


def _deep_merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in over.items():
        nested = isinstance(value, dict) and isinstance(base.get(key), dict)
        merged[key] = _deep_merged(base[key], value) if nested else value
    return merged


def load_config_file(path: Path, preset: str | None = None) -> TrainConfig:
    """A run config from YAML: ``preset:`` plus any TrainConfig fields (``hyperparams:`` merged);
    ``preset``, when given, over the file's."""
    data = yaml.safe_load(Path(path).read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of config fields")
    file_preset = data.pop("preset", DEFAULT_PRESET)
    return build_config(file_preset if preset is None else preset, data)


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
