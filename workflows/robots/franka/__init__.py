"""A Franka Panda/FR3 as a scraping robot (franky, libfranka's bindings), and a franky-sim rig to try
it on: ``config.py`` (:class:`FrankaConfig`), ``robot.py`` (:class:`FrankaScrapingRobot`),
``rig.py`` (the simulated cell, MuJoCo) and ``channel.py`` (the rig's side channel).

Importing this package loads neither franky nor MuJoCo: the factory imports the driver on first use.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Protocol

from workflows.envs.config import PowderSpec, ScraperSpec, TaskSpec, VialSpec
from workflows.robots.franka.config import FrankaConfig

if TYPE_CHECKING:
    from workflows.robots.franka.robot import FrankaScrapingRobot


class ScrapeSetup(Protocol):
    """What the driver needs of a run's parameters (``workflows.scraping.params.ScrapeParams`` is one)."""

    @property
    def vial(self) -> VialSpec: ...
    @property
    def scraper(self) -> ScraperSpec: ...
    @property
    def powder(self) -> PowderSpec: ...
    @property
    def press_force_n(self) -> float | None: ...


__all__ = ["FrankaConfig", "make_scraping_robot", "open_for_run"]


def open_for_run(config: FrankaConfig, params: ScrapeSetup) -> FrankaScrapingRobot:
    """The arm ``config`` describes, set up for the vial, scraper and powder of ``params``."""
    from workflows.robots.franka.robot import open_franka_robot

    spec = TaskSpec(vial=params.vial, scraper=params.scraper, powder=params.powder)
    return open_franka_robot(config, spec, press_force_n=params.press_force_n)


def make_scraping_robot(params: ScrapeSetup, robot_entry: Mapping[str, Any]) -> FrankaScrapingRobot:
    """The service's factory: ``robot_entry`` is a configured robot (name, kind, address, port and
    ``config``, FrankaConfig's fields without the address). libfranka's port is fixed (1337)."""
    config = FrankaConfig.model_validate({**robot_entry.get("config", {}), "address": robot_entry["address"]})
    return open_for_run(config, params)
