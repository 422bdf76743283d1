"""Build a scraping run from its parameters and record its results.

The composition: the simulated robot, wrapped by the stuck-scraper fault injector when the
parameters ask for faults; the chosen policy (a trained one loads torch, on demand only: a scripted
run starts without it); the run's sink, with telemetry beside it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym

import workflows.envs.registration  # noqa: F401  (registers the environments)
from workflows.envs.config import START_INSIDE_TOP
from workflows.envs.env import ScrapeEnv
from workflows.files import atomic_write_json
from workflows.messages import Message, TelemetryMessage
from workflows.protocols import CommandSource, Policy, Sink, null_sink
from workflows.robots.faults import StuckScraperFaults
from workflows.robots.interface import ScrapingRobot
from workflows.robots.simulated import SimulatedScrapingRobot
from workflows.scraping.params import ScrapeParams
from workflows.scraping.procedure import EventLog, ScrapingRun
from workflows.scripted import ScriptedScraper


def make_robot(params: ScrapeParams) -> SimulatedScrapingRobot:
    env = gym.make(
        "scrapelab/PandaScrape-v0",
        vial=params.vial.model_dump(),
        scraper=params.scraper.model_dump(),
        powder=params.powder.model_dump(),
        start=START_INSIDE_TOP.model_dump(),
    ).unwrapped
    assert isinstance(env, ScrapeEnv)
    return SimulatedScrapingRobot(env, press_force_n=params.press_force_n)


def make_policy(params: ScrapeParams, robot: SimulatedScrapingRobot) -> Policy:
    """'scripted', 'default' (the shipped TQC policy) or the path of a policy.zip / model zip."""
    if params.policy == "scripted":
        return ScriptedScraper(robot.env.spec_)
    # torch and stable-baselines3 take seconds to import: only a trained policy pays for them.
    from workflows.training.policy import DEFAULT_POLICY, load_policy

    path = DEFAULT_POLICY if params.policy == "default" else Path(params.policy)
    return load_policy(path).for_env(robot.env)


def with_telemetry(sink: Sink, telemetry: Sink, robot: SimulatedScrapingRobot) -> Sink:
    """Every message to ``sink`` and to ``telemetry``; telemetry frames also carry the pass's goal
    (world frame, m), which viewers draw and the run's own messages do not send."""

    def send(msg: Message, /) -> None:
        sink(msg)
        goal = robot.env.task.goal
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
) -> dict[str, Any]:
    """Run the whole procedure and return its summary, also written to ``run_dir/summary.json``.

    ``telemetry`` (e.g. a Rerun recorder's or a viser view's non-blocking ``sink``) gets every
    message too, telemetry frames with the pass's goal added.
    """
    simulated = make_robot(params)
    try:
        policy = make_policy(params, simulated)
        out = sink or null_sink
        if telemetry is not None:
            out = with_telemetry(out, telemetry, simulated)
        log = EventLog(out)  # the run's events and the fault injector's, in one summary
        robot: ScrapingRobot = StuckScraperFaults(simulated, params.faults, log) if params.faults else simulated
        run = ScrapingRun(params, robot, policy, sink=log, commands=commands, telemetry_every=telemetry_every)
        summary = run.run()
    finally:
        simulated.env.close()
    if run_dir is not None:
        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(run_dir / "summary.json", summary)
    return summary
