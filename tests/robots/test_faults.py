"""The stuck-scraper fault as a robot wrapper: where it jams, what frees it, and a run that never
sees it (a robot with no fault methods at all)."""

import threading

import numpy as np
import pytest

from workflows.messages import EventKind, EventMessage, Message, StateMessage
from workflows.protocols import CommandQueue
from workflows.robots import ScrapingRobotWrapper, StuckScraperFaults
from workflows.scraping.params import ScrapeParams, StuckFault
from workflows.scraping.procedure import ScrapingRun
from workflows.scraping.runner import make_robot, run_scrape
from workflows.scripted import ScriptedScraper

RETREAT = 80  # control steps: more than a free retreat ever takes from the bottom of the vial


@pytest.fixture
def simulated():
    robot = make_robot(ScrapeParams(policy="scripted"))
    yield robot
    robot.env.close()


def stuck_at(region: int, pass_index: int, after_steps: int = 8) -> StuckFault:
    return StuckFault.model_validate({"region": region, "pass": pass_index, "after_steps": after_steps})


def scrape_into_the_vial(robot, region: int, pass_index: int, steps: int = 20) -> None:
    """A pass of the scripted controller, stopped ``steps`` control steps in (the blade low in the vial)."""
    policy = ScriptedScraper(robot.robot.env.spec_)
    fb = robot.start_pass(seed=region * 1_000 + pass_index, region=region, pass_index=pass_index)
    for _ in range(steps):
        fb = robot.step(policy.predict(fb.observation)[0])


def retreat(robot) -> float:
    """How far the tool still is from the start pose after a full retreat, m."""
    for _ in range(RETREAT):
        robot.retreat_step()
    return robot.distance_to_start()


def test_a_jam_at_the_configured_pass_holds_the_tool_and_is_reported(simulated):
    events: list[Message] = []
    robot = StuckScraperFaults(simulated, [stuck_at(1, 2, after_steps=5)], events.append)
    robot.take_tool()
    scrape_into_the_vial(robot, region=1, pass_index=2)
    jammed_at = robot.distance_to_start()
    assert retreat(robot) > jammed_at - 0.001  # the retreat cannot pull the blade out
    [event] = events
    assert isinstance(event, EventMessage) and event.kind is EventKind.fault_injected
    assert (event.region, event.pass_index, event.data["after_steps"]) == (1, 2, 5)
    assert event.sim_time == pytest.approx(5 * simulated.control_period)


def test_rehoming_frees_the_jam_and_the_redone_pass_goes_through(simulated):
    events: list[Message] = []
    robot = StuckScraperFaults(simulated, [stuck_at(0, 0)], events.append)
    robot.take_tool()
    scrape_into_the_vial(robot, region=0, pass_index=0)
    assert retreat(robot) > 0.005
    robot.rehome()  # the run's answer to the operator's reset
    scrape_into_the_vial(robot, region=0, pass_index=0)  # the interrupted pass, again: no second jam
    assert retreat(robot) < 0.003
    assert len(events) == 1


def test_other_passes_and_a_robot_without_faults_never_jam(simulated):
    events: list[Message] = []
    robot = StuckScraperFaults(simulated, [stuck_at(1, 0)], events.append)
    robot.take_tool()
    for region, pass_index in ((0, 0), (0, 1), (2, 0)):
        scrape_into_the_vial(robot, region, pass_index)
        assert retreat(robot) < 0.003
    assert events == [] and not robot.jammed


def test_a_run_with_no_faults_never_jams_and_its_robot_is_not_wrapped():
    messages: list[Message] = []
    summary = run_scrape(ScrapeParams(policy="scripted", regions=2, passes=2), sink=messages.append)
    assert summary["state"] == "succeeded" and summary["passes_done"] == 4
    kinds = {e["kind"] for e in summary["events"]}
    assert kinds.isdisjoint({"fault_injected", "stuck", "reset"})
    assert not [m for m in messages if isinstance(m, StateMessage) and m.state == "needs_attention"]


def test_the_run_meets_the_jam_asks_for_help_and_resumes_after_reset():
    commands = CommandQueue()
    states: list[StateMessage] = []

    def operator(msg: Message) -> None:
        if isinstance(msg, StateMessage):
            states.append(msg)
            if msg.state == "needs_attention":
                threading.Timer(0.2, commands.put, args=("reset",), kwargs={"by": "dana"}).start()

    params = ScrapeParams(policy="scripted", regions=2, passes=2, faults=[{"region": 0, "pass": 1}])
    summary = run_scrape(params, sink=operator, commands=commands)
    waiting = [s for s in states if s.state == "needs_attention"]
    assert [(s.region, s.pass_index) for s in waiting] == [(0, 1)]
    assert summary["state"] == "succeeded" and summary["passes_done"] == 4
    assert [e["kind"] for e in summary["events"] if e["kind"] in ("fault_injected", "stuck", "reset")] == [
        "fault_injected",
        "stuck",
        "reset",
    ]


def test_the_procedure_drives_a_robot_that_has_no_fault_methods(simulated):
    """A hardware driver has no jam switch: the run needs only the ScrapingRobot interface. The
    faults in its parameters are the composition's business (runner.py), not the procedure's."""
    robot = ScrapingRobotWrapper(simulated)  # the interface's methods, nothing else
    assert not hasattr(robot, "jam_tool") and not hasattr(robot, "free_tool")
    params = ScrapeParams(policy="scripted", regions=2, passes=1, faults=[{"region": 1, "pass": 0}])
    summary = ScrapingRun(params, robot, ScriptedScraper(simulated.env.spec_)).run()
    assert summary["state"] == "succeeded" and summary["passes_reached_goal"] == 2
    assert not {"fault_injected", "stuck"} & {e["kind"] for e in summary["events"]}
    assert np.all(robot.powder_map() <= robot.initial_powder())
