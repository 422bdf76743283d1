"""FrankaScrapingRobot driven through ScrapingRun against a real franky-sim rig process."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from tests.robots.franka.conftest import Rig
from workflows.messages import CommandName, EventMessage, Message, StateMessage, TelemetryMessage
from workflows.protocols import CommandQueue
from workflows.robots.franka import FrankaConfig, make_scraping_robot
from workflows.robots.franka.channel import RigChannel
from workflows.robots.franka.launch import spawn_rig
from workflows.scraping import runner
from workflows.scraping.params import ScrapeParams, StuckFault
from workflows.scraping.procedure import ScrapingRun

RUN_TIMEOUT_S = 240


class PressDown:
    """A policy that drives the blade straight down: into the vial's floor."""

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        return np.array([0.0, 0.0, -1.0], dtype=np.float32), None


class Recorder:
    """A sink that keeps every message, and can act when one arrives."""

    def __init__(self) -> None:
        self.messages: list[Message] = []
        self.on_message: Any = None

    def __call__(self, msg: Message, /) -> None:
        self.messages.append(msg)
        if self.on_message is not None:
            self.on_message(msg)

    def states(self) -> list[str]:
        return [m.state for m in self.messages if isinstance(m, StateMessage)]


def run_in_thread(target: Any) -> dict[str, Any]:
    """Run ``target`` with a deadline: a hang fails the test instead of the suite."""
    result: dict[str, Any] = {}

    def work() -> None:
        result["summary"] = target()

    thread = threading.Thread(target=work, daemon=True)
    thread.start()
    thread.join(RUN_TIMEOUT_S)
    assert not thread.is_alive(), f"the run did not end within {RUN_TIMEOUT_S} s"
    return result["summary"]


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValidationError, match="collision_force_n"):
        FrankaConfig(address="robot", collision_force_n=22.0)  # below the 25 N backstop
    with pytest.raises(ValidationError, match="backstop_force_n"):
        FrankaConfig(address="robot", force_limit_n=30.0)
    with pytest.raises(ValidationError, match="wrench_sorce"):
        FrankaConfig.model_validate({"address": "robot", "wrench_sorce": "ft_sensor"})
    with pytest.raises(ValidationError, match="home_joints"):
        FrankaConfig(address="robot", home_joints=(0.0, 0.0, 0.0, 0.5, 0.0, 1.9, 0.7))
    with pytest.raises(ValidationError, match="side_channel"):
        FrankaConfig(address="robot", side_channel="no-port")


def test_two_regions_one_pass_complete_with_the_rigs_powder(rig: Rig) -> None:
    params = ScrapeParams(policy="scripted", regions=24, passes=1, only_regions=[0, 1], robot="rig")
    log = Recorder()
    summary = run_in_thread(lambda: runner.run_scrape(params, sink=log, robot_entry=rig.entry()))
    assert summary["state"] == "succeeded", summary["reason"]
    assert summary["passes_done"] == 2 and summary["regions_scraped"] == [0, 1]
    assert summary["powder_measured"] is True and summary["powder_recovered"] is not None
    kinds = [e["kind"] for e in summary["events"]]
    assert kinds.count("tool_taken") == 2 and "vial_rotated" in kinds
    frames = [m for m in log.messages if isinstance(m, TelemetryMessage)]
    assert frames and all(len(f.joints) == 7 for f in frames)


def test_force_limit_cuts_the_pass_and_retreats_at_once(rig: Rig) -> None:
    params = ScrapeParams(policy="scripted", regions=24, passes=1, only_regions=[0], robot="rig", press_force_n=None)
    robot = make_scraping_robot(params, rig.entry())
    log = Recorder()
    try:
        summary = run_in_thread(lambda: ScrapingRun(params, robot, PressDown(), sink=log).run())
    finally:
        robot.close()
    (result,) = summary["per_pass"]
    assert result["cut_by"] == "force_limit" and result["peak_fz_n"] > params.force_limit_n
    # The step after the one over the limit is already the retreat's, and the blade rises at once:
    # within 3 control steps (what the arm measures lags its command by a step, more on a loaded
    # machine: CI once saw the first retreat step 25 um lower, still settling from the press).
    order = log.messages
    cut = next(i for i, m in enumerate(order) if isinstance(m, EventMessage) and m.kind == "force_limit")
    following = order[cut + 1]
    assert isinstance(following, StateMessage) and following.state == "retreating"
    before = next(m for m in reversed(order[:cut]) if isinstance(m, TelemetryMessage))
    after = [m for m in order[cut:] if isinstance(m, TelemetryMessage)][:3]
    assert after[0].step == before.step + 1
    assert max(m.tcp[2] for m in after) > before.tcp[2], [m.tcp[2] for m in [before, *after]]
    assert summary["state"] == "succeeded"


def test_jammed_scraper_needs_attention_then_reset_completes(rig: Rig) -> None:
    params = ScrapeParams(
        policy="scripted",
        regions=24,
        passes=1,
        only_regions=[0],
        robot="rig",
        faults=[StuckFault.model_validate({"region": 0, "pass": 0, "after_steps": 30})],
    )
    commands = CommandQueue()
    log = Recorder()
    freed: list[float] = []

    def on_message(msg: Message) -> None:
        if isinstance(msg, StateMessage) and msg.state == "needs_attention" and not freed:
            freed.append(time.monotonic())
            commands.put(CommandName.reset, by="test")  # the fault injector frees the blade on rehome

    log.on_message = on_message
    summary = run_in_thread(lambda: runner.run_scrape(params, sink=log, commands=commands, robot_entry=rig.entry()))
    states = log.states()
    assert "needs_attention" in states, states
    assert states.index("needs_attention") < len(states) - 1
    assert summary["state"] == "succeeded", summary["reason"]
    kinds = [e["kind"] for e in summary["events"]]
    assert "fault_injected" in kinds and "stuck" in kinds and "reset" in kinds
    assert summary["per_pass"][0]["resumed_after_reset"] is True


def test_abort_during_a_pass_stops_the_robot(rig: Rig) -> None:
    params = ScrapeParams(policy="scripted", regions=24, passes=2, only_regions=[0], robot="rig")
    commands = CommandQueue()
    log = Recorder()

    def on_message(msg: Message) -> None:
        if isinstance(msg, TelemetryMessage) and msg.step == 10:
            commands.put(CommandName.abort, by="test")

    log.on_message = on_message
    summary = run_in_thread(lambda: runner.run_scrape(params, sink=log, commands=commands, robot_entry=rig.entry()))
    assert summary["state"] == "aborted" and "aborted by test" in summary["reason"]
    assert summary["control_steps"] < 2 * 50
    channel = RigChannel(rig.host, rig.side_port)
    try:
        first = np.asarray(channel.request("probe")["tip"])
        time.sleep(0.5)
        second = np.asarray(channel.request("probe")["tip"])
    finally:
        channel.close()
    assert np.linalg.norm(second - first) < 2e-4, "the arm still moves after the abort"


def test_killing_the_simulator_asks_a_person_and_abort_then_ends_the_run(own_rig: Rig) -> None:
    # The arm may be left in the vial: a lost connection stops the run and asks a person, as a
    # stuck scraper does; a reset finds it still gone (and asks again), an abort ends the run.
    params = ScrapeParams(policy="scripted", regions=24, passes=3, only_regions=[0], robot="rig")
    commands = CommandQueue()
    log = Recorder()
    asked: list[str] = []

    def on_message(msg: Message) -> None:
        if isinstance(msg, TelemetryMessage) and msg.step == 5:
            own_rig.process.kill()
        if isinstance(msg, StateMessage) and msg.state == "needs_attention":
            asked.append(msg.reason)
            commands.put(CommandName.reset if len(asked) == 1 else CommandName.abort, by="test")

    log.on_message = on_message
    started = time.monotonic()
    summary = run_in_thread(lambda: runner.run_scrape(params, sink=log, commands=commands, robot_entry=own_rig.entry()))
    assert summary["state"] == "aborted" and "aborted by test" in summary["reason"]
    assert len(asked) == 2 and all("robot unreachable" in reason for reason in asked)
    kinds = [m.kind.value for m in log.messages if isinstance(m, EventMessage)]
    assert kinds.count("robot_unreachable") >= 2 and "reset" in kinds
    assert time.monotonic() - started < 120


def test_a_reset_reconnects_to_a_simulator_that_is_back_and_the_run_completes(own_rig: Rig) -> None:
    # The arm comes back (a new franky-sim on the same address and side port): the operator's reset
    # connects again, re-homes and redoes the pass.
    params = ScrapeParams(policy="scripted", regions=24, passes=1, only_regions=[0], robot="rig")
    commands = CommandQueue()
    log = Recorder()

    def on_message(msg: Message) -> None:
        if isinstance(msg, TelemetryMessage) and msg.step == 5 and own_rig.process.poll() is None:
            own_rig.process.kill()
            own_rig.process.wait(10)
        if isinstance(msg, StateMessage) and msg.state == "needs_attention":
            if own_rig.process.poll() is not None:  # back (once): the fixture stops the new one
                own_rig.process = spawn_rig(own_rig.host, own_rig.side_port)
            commands.put(CommandName.reset, by="test")  # again if a slow machine's rig was not ready yet

    log.on_message = on_message
    summary = run_in_thread(lambda: runner.run_scrape(params, sink=log, commands=commands, robot_entry=own_rig.entry()))
    assert summary["state"] == "succeeded", summary["reason"]
    assert summary["passes_done"] == 1 and summary["per_pass"][0]["resumed_after_reset"] is True
    kinds = [e["kind"] for e in summary["events"]]
    assert kinds.count("robot_unreachable") >= 1 and kinds.count("reset") >= 1
    assert kinds.count("robot_unreachable") == log.states().count("needs_attention")  # asked once per loss


def test_without_a_side_channel_the_powder_is_not_measured(rig: Rig) -> None:
    params = ScrapeParams(policy="scripted", regions=24, passes=1, only_regions=[0], robot="rig")
    entry = rig.entry()
    entry["config"]["side_channel"] = None  # as on a real arm: libfranka only
    summary = run_in_thread(lambda: runner.run_scrape(params, robot_entry=entry))
    assert summary["state"] == "succeeded"
    assert summary["powder_measured"] is False and summary["powder_recovered"] is None
    assert "powder not measured" in summary["reason"]
    assert summary["target_met"] is None


def test_a_dry_run_scrapes_the_air_above_the_vial(rig: Rig) -> None:
    # The first test of a new cell: every motion of a run, lifted 10 cm; the blade never meets glass.
    params = ScrapeParams(policy="scripted", regions=24, passes=1, only_regions=[0], robot="rig")
    channel = RigChannel(rig.host, rig.side_port)
    tips: list[np.ndarray] = []
    log = Recorder()

    def on_message(msg: Message) -> None:
        if isinstance(msg, TelemetryMessage) and msg.step % 5 == 0:
            tips.append(np.asarray(channel.request("probe")["tip"]))

    log.on_message = on_message
    try:
        entry = rig.entry(dry_run_height_m=0.1)
        summary = run_in_thread(lambda: runner.run_scrape(params, sink=log, robot_entry=entry))
    finally:
        channel.close()
    assert summary["state"] == "succeeded", summary["reason"]
    (only,) = summary["per_pass"]
    assert not only["reached_goal"] and only["contact_ratio"] == 0.0 and only["peak_force_n"] < 1.0
    rim = params.vial.floor_thickness + params.vial.height
    assert len(tips) >= 5 and min(tip[2] for tip in tips) > rim + 0.03, "the blade went down into the vial"
