"""The robots a scraping run drives: the interface (``interface.py``), the simulated Panda behind it
(``simulated.py``) and the wrappers that add a behaviour around any of them (``faults.py``).

Importing the package loads no simulator: :class:`SimulatedScrapingRobot` (pybullet) loads on first
use, so that a hardware driver or the web process can use the interface alone.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from workflows.robots.faults import JammableRobot, StuckAt, StuckScraperFaults
from workflows.robots.interface import (
    Feedback,
    RobotFault,
    RobotUnreachable,
    ScrapingRobot,
    ScrapingRobotWrapper,
)

if TYPE_CHECKING:
    from workflows.robots.simulated import SimulatedScrapingRobot

__all__ = [
    "Feedback",
    "JammableRobot",
    "RobotFault",
    "RobotUnreachable",
    "ScrapingRobot",
    "ScrapingRobotWrapper",
    "SimulatedScrapingRobot",
    "StuckAt",
    "StuckScraperFaults",
]


def __getattr__(name: str) -> Any:
    if name == "SimulatedScrapingRobot":  # pybullet only for whoever asks for the simulation
        from workflows.robots import simulated

        return simulated.SimulatedScrapingRobot
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
