"""Build a scraping run from its parameters and record its results.

The composition: the simulated robot, wrapped by the stuck-scraper fault injector when the
parameters ask for faults; the chosen policy (a trained one loads torch, on demand only: a scripted
run starts without it); the run's sink, with telemetry beside it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias, overload

import gymnasium as gym

import workflows.envs.registration  # noqa: F401  (registers the environments)
from workflows.envs.config import START_INSIDE_TOP
from workflows.envs.env import ScrapeEnv
from workflows.files import atomic_write_json
from workflows.messages import Message, TelemetryMessage
from workflows.policies import policy_world
from workflows.protocols import CommandSource, Policy, Sink, null_sink
from workflows.robots.faults import StuckScraperFaults
from workflows.robots.interface import ScrapingRobot
from workflows.robots.simulated import SimulatedScrapingRobot
from workflows.scraping.params import ScrapeParams, with_policy_world, world_differences
from workflows.scraping.procedure import EventLog, ScrapingRun
from workflows.scripted import ScriptedScraper

if TYPE_CHECKING:
    from workflows.robots.franka.robot import FrankaScrapingRobot

RunRobot: TypeAlias = "SimulatedScrapingRobot | FrankaScrapingRobot"


@overload
def make_robot(params: ScrapeParams, robot_entry: None = None) -> SimulatedScrapingRobot: ...
@overload
def make_robot(params: ScrapeParams, robot_entry: Mapping[str, Any] | None) -> RunRobot: ...
def make_robot(params: ScrapeParams, robot_entry: Mapping[str, Any] | None = None) -> RunRobot:
    """The robot the run drives, by ``robot_entry``: the service's entry for ``params.robot`` (name,
    kind, address, port, config: the driver's FrankaConfig fields, validated), None in a terminal.

    'sim' is the built-in simulation, one per run; a Franka is the driver's, built by its factory
    ``workflows.robots.franka.make_scraping_robot(params, robot_entry)`` (a ScrapingRobot).
    """
    if robot_entry is not None and robot_entry["kind"] == "franka":
        # franky loads only for a real arm; the factory is the driver's (workflows/robots/franka/).
        from workflows.robots.franka import make_scraping_robot

        return make_scraping_robot(params, robot_entry)
    if params.robot != "sim" or (robot_entry is not None and robot_entry["kind"] != "sim"):
        raise ValueError(
            f"robot {params.robot!r} is not the simulation and no entry of it was given: a run in the "
            "terminal drives 'sim'; the service's robots are configured by SCRAPELAB_ROBOTS"
        )
    env = gym.make(
        "scrapelab/PandaScrape-v0",
        vial=params.vial.model_dump(),
        scraper=params.scraper.model_dump(),
        powder=params.powder.model_dump(),
        start=START_INSIDE_TOP.model_dump(),
    ).unwrapped
    assert isinstance(env, ScrapeEnv)
    return SimulatedScrapingRobot(env, press_force_n=params.press_force_n)


def make_policy(params: ScrapeParams, robot: RunRobot) -> Policy:
    """'scripted', 'default' (the shipped TQC policy) or the path of a policy.zip / model zip.

    On the simulation the policy reads the env's frame; on a Franka, the driver's task frame, which
    is the simulation's world by construction (``observation_origin``: the vial's floor centre).
    """
    if params.policy == "scripted":
        return ScriptedScraper(robot.env.spec_ if isinstance(robot, SimulatedScrapingRobot) else robot.spec)
    # torch and stable-baselines3 take seconds to import: only a trained policy pays for them.
    from workflows.policies import resolve_policy_path
    from workflows.training.policy import load_policy

    policy = load_policy(resolve_policy_path(params.policy))
    if isinstance(robot, SimulatedScrapingRobot):
        return policy.for_env(robot.env)
    policy.origin = robot.observation_origin
    return policy


def _goal(robot: RunRobot) -> Any:
    return robot.env.task.goal if isinstance(robot, SimulatedScrapingRobot) else robot.goal


def close_robot(robot: RunRobot) -> None:
    if isinstance(robot, SimulatedScrapingRobot):
        robot.env.close()
    else:
        robot.close()


def with_telemetry(sink: Sink, telemetry: Sink, robot: RunRobot) -> Sink:
    """Every message to ``sink`` and to ``telemetry``; telemetry frames also carry the pass's goal
    (world frame, m), which viewers draw and the run's own messages do not send."""

    def send(msg: Message, /) -> None:
        sink(msg)
        goal = _goal(robot)
        if isinstance(msg, TelemetryMessage) and goal is not None:
            msg = msg.model_copy(update={"goal": [round(float(x), 6) for x in goal]})
        telemetry(msg)

    return send


def run_scrape(
    params: ScrapeParams,
    run_dir: Path | None = None,
    sink: Sink | None = None,
    commands: CommandSource | None = None,
    telemetry_every: int = 1,
    telemetry: Sink | None = None,
    robot_entry: Mapping[str, Any] | None = None,
    robot: RunRobot | None = None,
) -> dict[str, Any]:
    """Run the whole procedure and return its summary, also written to ``run_dir/summary.json``.

    The run takes its policy's world (:func:`~workflows.scraping.params.with_policy_world`): what
    ``params`` leaves unset of the vial, scraper and powder is the policy's; where ``params`` sets it
    otherwise, the run says so in a ``policy_world_differs`` event.

    ``telemetry`` (e.g. a Rerun recorder's or a viser view's non-blocking ``sink``) gets every
    message too, telemetry frames with the pass's goal added. ``robot_entry``: see :func:`make_robot`.
    ``robot``: an opened robot to drive instead (e.g. ``workflows.robots.franka.open_for_run``'s);
    the caller closes it.
    """
    world = policy_world(params.policy)  # the policy's vial, scraper and powder, under what params set
    params = with_policy_world(params, world)
    simulated = robot if robot is not None else make_robot(params, robot_entry)
    try:
        policy = make_policy(params, simulated)
        out = sink or null_sink
        if telemetry is not None:
            out = with_telemetry(out, telemetry, simulated)
        log = EventLog(out)  # the run's events and the fault injector's, in one summary
        driven: ScrapingRobot = StuckScraperFaults(simulated, params.faults, log) if params.faults else simulated
        run = ScrapingRun(
            params,
            driven,
            policy,
            sink=log,
            commands=commands,
            telemetry_every=telemetry_every,
            world_differences=world_differences(params, world),
        )
        summary = run.run()
    finally:
        if robot is None:
            close_robot(simulated)
    if run_dir is not None:
        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(run_dir / "summary.json", summary)
    return summary
