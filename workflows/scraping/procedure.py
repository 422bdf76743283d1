"""The autonomous vial-scraping procedure of the paper, with force safety and the stuck scraper.

For each selected region of the wall: take the scraper, run ``passes`` passes (each from the start
pose to a goal at the bottom of the vial, one 50-step episode, then back to the start pose), put the
scraper back, turn the vial by one region. A force over the limit cuts the pass and retreats in the
same control step. A retreat the tool cannot follow (jammed) for ``stuck_timeout_s`` puts the run in
``needs_attention``: the robot holds still until an operator sends ``reset`` (freed by hand: re-home,
redo the interrupted pass) or ``abort``. A toppled vial fails the run. A run that scraped every
selected region succeeds; when a force limit cut any of its passes its reason starts "with warnings:
N of M passes cut by the force limit" and its ``target_met`` is false (powder taken off over a limit
was not taken off safely); when it recovered less powder than ``powder_target`` its reason says so,
how much and why (passes cut by a force limit, passes short of the bottom). Each is also an event,
so that a partial success never reads as a plain one.

A robot that stops itself (:class:`~workflows.robots.interface.RobotFault`: a reflex, a control
error) puts the run in ``needs_attention`` with the fault as its reason, as a stuck scraper does; one
that no longer answers (:class:`~workflows.robots.interface.RobotUnreachable`) during a pass asks
for a person too (the arm may be in the vial), saying "robot unreachable"; outside a pass it fails
the run. A robot that cannot measure the powder (a NaN map: a real cell) scrapes every selected
region and its summary says "powder not measured" instead of a figure.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from workflows.messages import (
    Command,
    CommandName,
    EventKind,
    EventMessage,
    HeartbeatMessage,
    Message,
    PowderMessage,
    ProgressMessage,
    StateMessage,
    TelemetryMessage,
)
from workflows.protocols import CommandQueue, CommandSource, Policy, Sink, null_sink
from workflows.robots.interface import Feedback, RobotFault, RobotUnreachable, ScrapingRobot
from workflows.scraping.params import RegionSelection, ScrapeParams

PASS_STEPS = 50
RETREAT_STEPS = 80
AT_START = 0.003  # m: the retreat is done within this distance of the start pose
FOLLOW = 0.0003  # m per control step: less than this while retreating is "not following"
ALL_SCRAPED = "all selected regions scraped"  # a succeeded run's reason, then what fell short


class RunState(StrEnum):
    starting = "starting"
    taking_tool = "taking_tool"
    scraping = "scraping"
    retreating = "retreating"
    returning_tool = "returning_tool"
    rotating = "rotating"
    needs_attention = "needs_attention"
    succeeded = "succeeded"
    failed = "failed"
    aborted = "aborted"


TERMINAL = {RunState.succeeded, RunState.failed, RunState.aborted}

# Events that answer a command: they say who sent it (None when the command did not say).
_BY_WHOM = frozenset({EventKind.reset, EventKind.abort, EventKind.command_ignored})


@dataclass
class PassResult:
    region: int
    pass_index: int
    reached_goal: bool
    steps: int
    contact_ratio: float
    peak_force_n: float
    peak_fz_n: float
    powder_removed: float
    cut_by: str | None = None
    resumed_after_reset: bool = False


@dataclass
class _Outcome:
    """How a pass or a retreat ended, when not normally."""

    end: str | None = None  # "aborted", "failed", "reset"
    reason: str = ""


@dataclass
class RunRecord:
    passes: list[PassResult] = field(default_factory=list)
    skipped_regions: list[int] = field(default_factory=list)


class EventLog:
    """A sink that passes every message on to ``sink`` and keeps each event, in the shape of a
    run's summary (``kind``, ``message``, ``region``, ``pass``, ``sim_time``, ``wall_time``, the
    event's ``by`` and ``data`` beside them).

    A run and the robot wrappers that report events of their own (a fault injector) share one, so
    that the summary lists every event of the run in the order it happened.
    """

    def __init__(self, sink: Sink = null_sink) -> None:
        self.sink = sink
        self.events: list[dict[str, Any]] = []

    def __call__(self, msg: Message, /) -> None:
        if isinstance(msg, EventMessage):
            self.events.append(event_record(msg))
        self.sink(msg)


def event_record(event: EventMessage) -> dict[str, Any]:
    """An event as a run's summary lists it (the job's result over REST): its extras flat."""
    record: dict[str, Any] = {
        "kind": event.kind.value,
        "message": event.message,
        "region": event.region,
        "pass": event.pass_index,
        "sim_time": event.sim_time,
        "wall_time": event.wall_time,
    }
    if "by" in event.model_fields_set:
        record["by"] = event.by
    return {**record, **event.data}


class ScrapingRun:
    """Drives a :class:`ScrapingRobot` through the procedure, telling ``sink`` what happens (typed
    messages of :mod:`workflows.messages`) and taking abort and reset from ``commands``.

    :meth:`run` returns the run's summary; the job's one result message is the edge's to send
    (``workflows/jobs.py``). Pass an :class:`EventLog` as ``sink`` to share it with a robot wrapper
    that reports events of its own: the summary then lists those too.
    """

    def __init__(
        self,
        params: ScrapeParams,
        robot: ScrapingRobot,
        policy: Policy,
        sink: Sink | None = None,
        commands: CommandSource | None = None,
        telemetry_every: int = 1,
        world_differences: list[str] | None = None,
    ) -> None:
        self.params = params
        self.world_differences = list(world_differences or [])
        self.robot = robot
        self.policy = policy
        self.log = sink if isinstance(sink, EventLog) else EventLog(sink or null_sink)
        self.sink: Sink = self.log
        self.commands: CommandSource = commands or CommandQueue()
        self.telemetry_every = telemetry_every
        self.state = RunState.starting
        self.reason = ""
        self.record = RunRecord()
        self.region = 0
        self.pass_index = 0
        self._step_count = 0
        self._accounted_powder = 0.0  # the powder recovered as the recorded passes say
        self._started = time.monotonic()

    # -- messages ---------------------------------------------------------------------------------
    def _set_state(self, state: RunState, reason: str = "") -> None:
        self.state = state
        self.reason = reason
        self.sink(StateMessage(state=state.value, reason=reason, region=self.region, pass_index=self.pass_index))

    def _event(self, kind: EventKind, text: str, by: str | None = None, **data: Any) -> None:
        fields: dict[str, Any] = {"by": by} if kind in _BY_WHOM else {}
        self.sink(
            EventMessage(
                kind=kind,
                message=text,
                region=self.region,
                pass_index=self.pass_index,
                sim_time=round(self._step_count * self.robot.control_period, 3),
                wall_time=time.time(),
                data=data,
                **fields,
            )
        )

    def _progress(self) -> None:
        self.sink(
            ProgressMessage(
                region=self.region,
                pass_index=self.pass_index,
                regions=self.params.regions,
                passes=self.params.passes,
                powder_recovered=self.powder_recovered() if self.powder_measured() else None,
            )
        )

    def _telemetry(self, fb: Feedback) -> None:
        self._step_count += 1
        if self._step_count % self.telemetry_every:
            return
        self.sink(
            TelemetryMessage(
                step=self._step_count,
                sim_time=round(self._step_count * self.robot.control_period, 3),
                joints=[round(float(q), 5) for q in fb.joint_angles],
                tcp=[round(float(x), 6) for x in fb.tcp],
                tcp_orientation=[round(float(x), 6) for x in fb.tcp_orientation],
                force=[round(float(f), 3) for f in fb.force],
                contact=fb.wall_contact,
                goal=[round(float(x), 6) for x in fb.observation["desired_goal"]],
                region=self.region,
                pass_index=self.pass_index,
            )
        )

    def powder_recovered(self) -> float:
        """The fraction of the vial's powder off its wall, over every region: one that a powder-based
        selection skipped as clean counts as recovered (it holds under ``powder_threshold`` of its own)."""
        initial = float(self.robot.initial_powder().sum())
        return 1.0 - float(self.robot.powder_map().sum()) / initial if initial > 0 else 0.0

    def powder_measured(self) -> bool:
        """Whether the robot measures the powder on the wall (a real cell does not: its map is NaN)."""
        return bool(np.isfinite(self.robot.initial_powder()).all())

    def target_met(self) -> bool:
        """Whether the run recovered ``powder_target`` (judged on the figure its summary shows) within
        its force limits: powder a pass took off before a limit cut it was recovered unsafely, so a run
        with a pass cut has not met its target, whatever its powder."""
        return self._passes_cut() == 0 and round(self.powder_recovered(), 6) >= self.params.powder_target

    # -- the procedure ----------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        self._started = time.monotonic()
        self._set_state(RunState.starting)
        if self.world_differences:
            self._event(
                EventKind.policy_world_differs,
                "this run's scene is not the one its policy learnt in: "
                f"{'; '.join(self.world_differences)}; it meets a contact it did not learn",
                differences=self.world_differences,
            )
        try:
            outcome = self._scrape_regions()
        except (RobotFault, RobotUnreachable) as err:
            # Outside a pass (taking or returning the tool, turning the vial): nothing to redo, so stop.
            outcome = _Outcome("failed", _robot_reason(err))
            kind = EventKind.robot_fault if isinstance(err, RobotFault) else EventKind.robot_unreachable
            self._event(kind, outcome.reason)
        if outcome.end == "aborted":
            final, reason = RunState.aborted, outcome.reason
        elif outcome.end == "failed":
            final, reason = RunState.failed, outcome.reason
        else:
            final, reason = RunState.succeeded, self._scraped_reason()
        self._set_state(final, reason)
        return self.summary()

    def _scrape_regions(self) -> _Outcome:
        outcome = _Outcome()
        for region in self._regions():
            self.region, self.pass_index = region, 0
            self._turn_vial_to(region)
            if self._clean(region):
                self.record.skipped_regions.append(region)
                self._event(EventKind.region_skipped, f"region {region + 1} holds no powder: skipped")
                continue
            self._set_state(RunState.taking_tool)
            self.robot.take_tool()
            self._event(EventKind.tool_taken, "scraper taken from its holder")
            pass_index = 0
            resumed = False
            while pass_index < self.params.passes:
                self.pass_index = pass_index
                outcome = self._pass(region, pass_index, resumed)
                resumed = False
                if outcome.end == "reset":
                    resumed = True  # redo the interrupted pass after re-homing
                    continue
                if outcome.end:
                    break
                pass_index += 1
            if outcome.end in ("aborted", "failed"):
                break
            self._set_state(RunState.returning_tool)
            self.robot.return_tool()
            self._event(EventKind.tool_returned, "scraper back in its holder")
        return outcome

    def _regions(self) -> list[int]:
        return list(self.params.only_regions) if self.params.only_regions else list(range(self.params.regions))

    def _turn_vial_to(self, region: int) -> None:
        # Region r faces the tool when the vial has turned by -r regions (clockwise from above).
        target = -region * 2 * math.pi / self.params.regions
        delta = (target - self.robot.vial_rotation() + math.pi) % (2 * math.pi) - math.pi
        if abs(delta) > 1e-9:
            self._set_state(RunState.rotating)
            self.robot.rotate_vial(delta)
            self._event(EventKind.vial_rotated, f"vial turned to region {region + 1}", angle_rad=round(delta, 6))

    def region_sectors(self, region: int) -> np.ndarray:
        """Powder-map sectors whose centre lies in this region (both in the vial's frame)."""
        sectors = self.params.powder.sectors
        width = 2 * math.pi / self.params.regions
        centres = np.arange(sectors) * 2 * math.pi / sectors
        offset = (centres - region * width + math.pi) % (2 * math.pi) - math.pi
        return np.nonzero((offset >= -width / 2 - 1e-9) & (offset < width / 2 - 1e-9))[0]

    def _clean(self, region: int) -> bool:
        """Powder-only selection: the region's wall holds (almost) nothing, by the powder map."""
        if self.params.region_selection is not RegionSelection.powder or not self.powder_measured():
            return False  # without a powder reading, every region is scraped
        sectors = self.region_sectors(region)
        initial = float(self.robot.initial_powder()[sectors].sum())
        left = float(self.robot.powder_map()[sectors].sum())
        return initial == 0.0 or left <= self.params.powder_threshold * initial

    def _pass(self, region: int, pass_index: int, resumed: bool) -> _Outcome:
        """One pass and its retreat; a robot fault during it asks an operator, as a stuck scraper does."""
        try:
            return self._scrape_pass(region, pass_index, resumed)
        except RobotUnreachable as err:  # the arm may still be in the vial: a person looks, then resets
            return self._needs_attention(None, _robot_reason(err), EventKind.robot_unreachable)
        except RobotFault as err:
            return self._needs_attention(None, _robot_reason(err), EventKind.robot_fault)

    def _scrape_pass(self, region: int, pass_index: int, resumed: bool) -> _Outcome:
        params = self.params
        seed = params.seed * 100_003 + region * 1_000 + pass_index
        fb = self.robot.start_pass(seed, region, pass_index)
        self._set_state(RunState.scraping)
        self._progress()
        steps = contact = 0
        peak = peak_z = removed = 0.0
        cut: str | None = None
        for _ in range(PASS_STEPS):
            command = self._command()
            if command is not None:
                return command
            action, _ = self.policy.predict(fb.observation, deterministic=True)
            fb = self.robot.step(action)
            self._telemetry(fb)
            steps += 1
            contact += int(fb.wall_contact)
            removed += fb.powder_removed
            magnitude, fz = float(np.linalg.norm(fb.force)), float(abs(fb.force[2]))
            peak, peak_z = max(peak, magnitude), max(peak_z, fz)
            if fb.vial_tilt > math.radians(params.topple_angle_deg):
                return self._topple(fb)
            if fz > params.force_limit_n:
                cut = "force_limit"
                self._event(
                    EventKind.force_limit,
                    f"|Fz| {fz:.1f} N over the {params.force_limit_n:g} N limit: pass cut, retreating",
                    force_n=round(fz, 2),
                )
                break
            if params.total_force_limit_n is not None and magnitude > params.total_force_limit_n:
                cut = "total_force_limit"
                self._event(
                    EventKind.total_force_limit,
                    f"|F| {magnitude:.1f} N over the {params.total_force_limit_n:g} N limit: pass cut, retreating",
                    force_n=round(magnitude, 2),
                )
                break
            if fb.reached_goal:
                break
        result = PassResult(
            region=region,
            pass_index=pass_index,
            reached_goal=fb.reached_goal and cut is None,
            steps=steps,
            contact_ratio=round(contact / max(steps, 1), 4),
            peak_force_n=round(peak, 3),
            peak_fz_n=round(peak_z, 3),
            powder_removed=round(removed, 6),
            cut_by=cut,
            resumed_after_reset=resumed,
        )
        outcome = self._retreat()
        if outcome.end != "reset":
            if self.powder_measured():
                # Everything off the wall since the last recorded pass: this pass's sweeps, its retreat
                # along the wall, an attempt redone after a reset; so the passes add up to the run's total.
                recovered = self.powder_recovered()
                result.powder_removed = round(recovered - self._accounted_powder, 6)
                self._accounted_powder = recovered
            self.record.passes.append(result)
        if self.powder_measured():
            self.sink(PowderMessage(cells=np.round(self.robot.powder_map(), 4).tolist()))
        return outcome

    def _retreat(self) -> _Outcome:
        self._set_state(RunState.retreating)
        stuck_for = 0.0
        previous = None
        for _ in range(RETREAT_STEPS):
            command = self._command()
            if command is not None:
                return command
            fb = self.robot.retreat_step()
            self._telemetry(fb)
            if fb.vial_tilt > math.radians(self.params.topple_angle_deg):
                return self._topple(fb)
            if self.robot.distance_to_start() < AT_START:
                return _Outcome()
            not_following = previous is not None and float(np.linalg.norm(fb.tcp - previous)) < FOLLOW
            over_limit = float(abs(fb.force[2])) > self.params.force_limit_n
            stuck_for = stuck_for + self.robot.control_period if (not_following or over_limit) else 0.0
            previous = fb.tcp
            if stuck_for >= self.params.stuck_timeout_s:
                return self._needs_attention(fb)
        return _Outcome()

    def _topple(self, fb: Feedback) -> _Outcome:
        tilt = math.degrees(fb.vial_tilt)
        limit = self.params.topple_angle_deg
        reason = f"vial toppled: tilted {tilt:.0f} degrees (limit {limit:.0f}); stand it up, preferably in a rack"
        self._event(EventKind.vial_toppled, reason, tilt_deg=round(tilt, 1))
        self.robot.hold()
        return _Outcome("failed", reason)

    def _needs_attention(self, fb: Feedback | None, fault: str = "", kind: EventKind = EventKind.stuck) -> _Outcome:
        """Hold still and wait for an operator: the scraper is stuck (``fb``, the last feedback) or the
        robot reported ``fault``; reset re-homes and redoes the pass, abort ends the run."""
        if fb is not None:
            self.robot.hold()
            force = round(float(np.linalg.norm(fb.force)), 2)
            reason = (
                f"the scraper is stuck in the vial (region {self.region + 1} of {self.params.regions}, pass "
                f"{self.pass_index + 1} of {self.params.passes}): the retreat did not "
                f"move it for {self.params.stuck_timeout_s:.1f} s (force {force:.0f} N). "
                "Free the scraper by hand, then send reset (or abort)."
            )
            self._event(EventKind.stuck, reason, force_n=force)
        else:
            reason = (
                f"{fault} (region {self.region + 1} of {self.params.regions}, pass {self.pass_index + 1} of "
                f"{self.params.passes}). Send reset to re-home and redo the pass (or abort)."
            )
            self._event(kind, reason)
        self._set_state(RunState.needs_attention, reason)
        last_beat = 0.0
        while True:
            command = self.commands.wait(timeout=0.2)
            if command is None:
                if time.monotonic() - last_beat > 1.0:
                    last_beat = time.monotonic()
                    self.sink(HeartbeatMessage(state=self.state.value))
                continue
            if command.cmd is CommandName.reset:
                self._event(
                    EventKind.reset,
                    "operator freed the scraper; re-homing and resuming the interrupted pass",
                    by=command.by,
                )
                try:
                    self.robot.rehome()
                except RobotUnreachable as err:  # still gone: ask again (abort ends the run)
                    return self._needs_attention(None, _robot_reason(err), EventKind.robot_unreachable)
                except RobotFault as err:  # still caught: ask again, with what the arm said now
                    return self._needs_attention(None, _robot_reason(err), EventKind.robot_fault)
                return _Outcome("reset")
            if command.cmd is CommandName.abort:
                return self._abort(command, can_retreat=False)

    def _command(self) -> _Outcome | None:
        for command in self.commands.poll():
            if command.cmd is CommandName.abort:
                return self._abort(command, can_retreat=True)
            if command.cmd is CommandName.reset:
                self._event(EventKind.command_ignored, "reset ignored: the run does not need attention", by=command.by)
        return None

    def _abort(self, command: Command, can_retreat: bool) -> _Outcome:
        self._event(EventKind.abort, "abort requested: stopping safely", by=command.by)
        if can_retreat:
            self._set_state(RunState.retreating, "abort")
            for _ in range(RETREAT_STEPS):
                fb = self.robot.retreat_step()
                self._telemetry(fb)
                if self.robot.distance_to_start() < AT_START:
                    break
        else:
            self._event(EventKind.retreat_skipped, "the scraper is stuck: no retreat; free it by hand")
        aborted = f"aborted by {command.by or 'operator'}"
        try:
            self.robot.hold()
            self._set_state(RunState.returning_tool)
            self.robot.return_tool()
        except (RobotUnreachable, RobotFault) as err:
            # The operator's decision stands; the arm could not be told more (it has stopped itself:
            # libfranka stops an arm whose controller goes silent).
            reason = _robot_reason(err)
            kind = EventKind.robot_fault if isinstance(err, RobotFault) else EventKind.robot_unreachable
            self._event(kind, f"{reason}: the scraper was not returned; see to the arm")
            return _Outcome("aborted", f"{aborted}; {reason}: the scraper was not returned")
        returned = "scraper back in its holder" if can_retreat else "scraper left for the operator"
        self._event(EventKind.tool_returned, returned)
        return _Outcome("aborted", aborted)

    # -- results ----------------------------------------------------------------------------------
    def _scraped_reason(self) -> str:
        """The reason of a run that scraped every selected region. Passes cut by a force limit come
        first ("with warnings: 25 of 120 passes cut by the force limit"); then, when it recovered less
        powder than its target, how much and what a chemist should look at. Each is also an event."""
        warnings = self._cuts_warning()
        if warnings:
            self._event(EventKind.passes_cut, warnings, passes_cut=self._passes_cut(), cut_by=self._cuts_by_limit())
        said = f"{ALL_SCRAPED} with warnings: {warnings}" if warnings else ALL_SCRAPED
        if not self.powder_measured():
            return f"{said}; powder not measured: this robot has no sensor for it, look at the vial"
        recovered, target = self.powder_recovered(), self.params.powder_target
        if round(recovered, 6) >= target:
            if warnings:  # the powder came off, but not within the limits: the target is not met
                return f"{said}; {_percent_below(recovered)} of the powder recovered, but not within the force limits"
            return ALL_SCRAPED
        shortfall = (
            f"only {_percent_below(recovered)} of the powder was recovered (target {_percent(target)}): "
            f"{self._why_powder_was_left()}"
        )
        self._event(
            EventKind.powder_target_missed,
            shortfall,
            powder_recovered=round(recovered, 6),
            powder_target=target,
            passes_cut=self._passes_cut(),
        )
        return f"{said}; {shortfall}" if warnings else f"{said}, but {shortfall}"

    def _cuts_by_limit(self) -> dict[str, int]:
        """How many passes each limit cut: ``{"force_limit": 20, "total_force_limit": 5}``."""
        return dict(Counter(p.cut_by for p in self.record.passes if p.cut_by is not None))

    def _cuts_warning(self) -> str:
        """``"25 of 120 passes cut by the force limit (|Fz| over 20 N: 20, |F| over 60 N: 5)"``, or ``""``."""
        cut = self._passes_cut()
        if not cut:
            return ""
        params = self.params
        limits = {"force_limit": f"|Fz| over {params.force_limit_n:g} N"}
        if params.total_force_limit_n is not None:
            limits["total_force_limit"] = f"|F| over {params.total_force_limit_n:g} N"
        by = ", ".join(f"{limits.get(name, name)}: {count}" for name, count in sorted(self._cuts_by_limit().items()))
        return f"{cut} of {len(self.record.passes)} passes cut by the force limit ({by})"

    def _powder_left_in(self, regions: list[int]) -> float:
        """The fraction of the vial's powder still on the wall of these regions."""
        initial = float(self.robot.initial_powder().sum())
        if not regions or initial <= 0:
            return 0.0
        sectors = np.unique(np.concatenate([self.region_sectors(region) for region in regions]))
        return float(self.robot.powder_map()[sectors].sum()) / initial

    def _passes_cut(self) -> int:
        return sum(1 for p in self.record.passes if p.cut_by is not None)

    def _why_powder_was_left(self) -> str:
        params = self.params
        done = len(self.record.passes)
        cut = self._passes_cut()
        short = sum(1 for p in self.record.passes if not p.reached_goal and p.cut_by is None)
        causes = []
        if cut:
            limits = f"|Fz| {params.force_limit_n:g} N" + (
                f", |F| {params.total_force_limit_n:g} N" if params.total_force_limit_n is not None else ""
            )
            cap = "off" if params.press_force_n is None else f"{params.press_force_n:g} N"
            causes.append(
                f"{cut} of {done} passes were cut by the force limit ({limits}), so look at the forces on the "
                f"scraper against that limit and at the press force cap (press_force_n: {cap})"
            )
        if short:
            causes.append(f"{short} of {done} passes ended short of the bottom of the vial")
        if params.only_regions:
            causes.append(f"only {len(params.only_regions)} of the {params.regions} regions were selected")
        left_in_skipped = self._powder_left_in(self.record.skipped_regions)
        if left_in_skipped >= 0.001:
            causes.append(
                f"the {len(self.record.skipped_regions)} regions skipped as clean still hold "
                f"{_percent_below(left_in_skipped)} of the powder (powder_threshold: {params.powder_threshold:g})"
            )
        if done and not (cut or short):
            causes.append(
                "every pass reached the bottom of the vial, so look at the powder map for where powder is "
                f"left; more passes per region (now {params.passes}) may recover it"
            )
        return "; ".join(causes) or "no pass ran"

    def summary(self) -> dict[str, Any]:
        regions: dict[int, dict[str, Any]] = {}
        for result in self.record.passes:
            entry = regions.setdefault(
                result.region, {"region": result.region, "passes": 0, "reached_goal": 0, "powder_removed": 0.0}
            )
            entry["passes"] += 1
            entry["reached_goal"] += int(result.reached_goal)
            entry["powder_removed"] = round(entry["powder_removed"] + result.powder_removed, 6)
        measured = self.powder_measured()
        if measured:
            # What a pass that did not finish (an abort, a topple) took off: its region's, unrecorded as a pass.
            rest = round(self.powder_recovered() - self._accounted_powder, 6)
            if rest > 0.0:
                entry = regions.setdefault(
                    self.region, {"region": self.region, "passes": 0, "reached_goal": 0, "powder_removed": 0.0}
                )
                entry["powder_removed"] = round(entry["powder_removed"] + rest, 6)
        sim_time = self._step_count * self.robot.control_period
        wall = time.monotonic() - self._started
        return {
            "state": self.state.value,
            "reason": self.reason,
            "powder_measured": measured,
            "powder_recovered": round(self.powder_recovered(), 6) if measured else None,
            "powder_target": self.params.powder_target,
            "target_met": self.target_met() if measured else None,
            "regions_scraped": sorted(regions),
            "regions_skipped": self.record.skipped_regions,
            "passes_done": len(self.record.passes),
            "passes_reached_goal": sum(int(p.reached_goal) for p in self.record.passes),
            "passes_cut": self._passes_cut(),
            "passes_cut_by": self._cuts_by_limit(),
            "duration_s": round(wall, 3),
            "sim_time_s": round(sim_time, 3),
            "real_time_factor": round(sim_time / wall, 2) if wall > 0 else None,
            "control_steps": self._step_count,
            "per_region": [regions[r] for r in sorted(regions)],
            "per_pass": [asdict(p) for p in self.record.passes],
            "events": self.log.events,
            "world_differences": self.world_differences,
            "params": self.params.model_dump(mode="json", by_alias=True),
        }


def _robot_reason(err: RobotFault | RobotUnreachable) -> str:
    text = str(err)
    if isinstance(err, RobotUnreachable) and "robot unreachable" not in text:
        text = f"robot unreachable: {text}"
    return text


def _percent(fraction: float) -> str:
    return f"{fraction * 100:.4g} %"


def _percent_below(fraction: float) -> str:
    """Rounded down to 0.1 %, so that a run just short of its target never reads as meeting it."""
    return f"{math.floor(round(fraction * 1000, 6)) / 10:.1f} %"
