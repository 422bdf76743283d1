"""The PandaScrape benchmark environments (pybullet, panda-gym, gymnasium).

Importing the package loads nothing heavy: ``config`` (the validated parameters) is used where
pybullet is not wanted, the web process included. The environment classes load on first use;
``import workflows.envs.registration`` registers the gymnasium ids.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from workflows.envs.config import (
    START_INSIDE_TOP,
    START_OUTSIDE,
    PowderProfile,
    PowderSpec,
    RewardSpec,
    ScraperSpec,
    StartRegion,
    TaskSpec,
    VialSpec,
)

if TYPE_CHECKING:
    from workflows.envs.env import PandaInsertScrapeEnv, PandaScrapeEnv, ScrapeEnv

_ENV_CLASSES = ("PandaInsertScrapeEnv", "PandaScrapeEnv", "ScrapeEnv")

__all__ = [
    "START_INSIDE_TOP",
    "START_OUTSIDE",
    "PandaInsertScrapeEnv",
    "PandaScrapeEnv",
    "PowderProfile",
    "PowderSpec",
    "RewardSpec",
    "ScrapeEnv",
    "ScraperSpec",
    "StartRegion",
    "TaskSpec",
    "VialSpec",
]


def __getattr__(name: str) -> Any:
    if name in _ENV_CLASSES:  # pybullet and panda-gym only for whoever asks for an environment
        from workflows.envs import env

        return getattr(env, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
