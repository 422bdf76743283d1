"""The PandaScrape benchmark environments (pybullet, panda-gym, gymnasium)."""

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
from workflows.envs.env import PandaInsertScrapeEnv, PandaScrapeEnv, ScrapeEnv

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
