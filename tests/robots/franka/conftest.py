"""A real franky-sim scraping rig (``scrapelab franka-sim``) on a loopback address of its own."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

pytest.importorskip(
    "franky", reason="franky (the Franka driver's bindings) is not installed: pip install -e '.[franka]'"
)
pytest.importorskip(
    "franky_sim", reason="franky-sim (the Franka simulator) is not installed: pip install -e '.[franka]'"
)

from workflows.robots.franka.launch import LoopbackRig as Rig
from workflows.robots.franka.launch import start_loopback_rig, stop_rig


def start_rig() -> Rig:
    return start_loopback_rig()


def _stop(rig: Rig) -> None:
    stop_rig(rig.process)


@pytest.fixture(scope="package")
def rig() -> Iterator[Rig]:
    """One rig for this package's tests, stopped after them: its MuJoCo loop takes a third of a core
    for as long as it runs, so it must not outlive the tests that use it."""
    started = start_rig()
    yield started
    _stop(started)


@pytest.fixture
def own_rig() -> Iterator[Rig]:
    """A rig for one test (one that kills it)."""
    started = start_rig()
    yield started
    _stop(started)


def start_gripper_rig() -> Rig:
    """A rig whose scraper stands in its holder, for the Franka Hand to take (``--tool gripper``)."""
    return start_loopback_rig(["--tool", "gripper"])
