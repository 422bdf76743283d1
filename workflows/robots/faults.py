"""Fault injection as a robot wrapper: :class:`StuckScraperFaults` jams the scraper of the robot it
wraps where a run's parameters say, so that the run meets the fault as it would on the bench (the
retreat cannot move the tool; the run asks an operator) and knows nothing of how it was made.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Protocol

import numpy as np

from workflows.messages import EventKind, EventMessage
from workflows.protocols import Sink
from workflows.robots.interface import Feedback, ScrapingRobot, ScrapingRobotWrapper


class JammableRobot(ScrapingRobot, Protocol):
    """A robot whose scraper can be made to jam: the simulation (a real arm has no such switch)."""

    def jam_tool(self) -> None:
        """Wedge the scraper in the vial: nothing the arm does moves it until :meth:`free_tool`."""
        ...

    def free_tool(self) -> None:
        """Free a jammed scraper (what the operator does by hand)."""
        ...


class StuckAt(Protocol):
    """Where a stuck-scraper fault happens (``workflows.scraping.params.StuckFault`` is one)."""

    @property
    def region(self) -> int: ...

    @property
    def pass_index(self) -> int: ...

    @property
    def after_steps(self) -> int:
        """Control steps into the pass."""
        ...


class StuckScraperFaults(ScrapingRobotWrapper):
    """Jams the scraper ``after_steps`` control steps into each configured (region, pass), once,
    and reports it on ``sink`` as a ``fault_injected`` event. :meth:`rehome` (the run's answer to
    the operator's reset) frees it first, as the operator's hands did.

    .. warning:: A fault fires once: the pass that the reset makes the run redo goes through.
    """

    def __init__(self, robot: JammableRobot, faults: Iterable[StuckAt], sink: Sink) -> None:
        super().__init__(robot)
        self.jammable = robot
        self.sink = sink
        self._due = {(fault.region, fault.pass_index): fault.after_steps for fault in faults}
        self._region = self._pass_index = 0
        self._steps_into_pass = 0
        self._steps = 0  # every control step so far: the run's simulated clock
        self.jammed = False

    def start_pass(self, seed: int, region: int, pass_index: int) -> Feedback:
        self._region, self._pass_index = region, pass_index
        self._steps_into_pass = 0
        return super().start_pass(seed, region, pass_index)

    def step(self, action: np.ndarray) -> Feedback:
        if self._due.get((self._region, self._pass_index)) == self._steps_into_pass:
            del self._due[(self._region, self._pass_index)]
            self._jam()
        self._steps_into_pass += 1
        self._steps += 1
        return super().step(action)

    def retreat_step(self) -> Feedback:
        self._steps += 1
        return super().retreat_step()

    def rehome(self) -> None:
        if self.jammed:
            self.jammable.free_tool()
            self.jammed = False
        super().rehome()

    def _jam(self) -> None:
        self.jammable.jam_tool()
        self.jammed = True
        self.sink(
            EventMessage(
                kind=EventKind.fault_injected,
                message="simulated fault: the scraper jams in the vial",
                region=self._region,
                pass_index=self._pass_index,
                sim_time=round(self._steps * self.control_period, 3),
                wall_time=time.time(),
                data={"after_steps": self._steps_into_pass},
            )
        )
