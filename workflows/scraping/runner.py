"""Build a scraping run from its parameters (simulated robot, chosen policy) and record its results."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym

import workflows.envs.registration  # noqa: F401  (registers the environments)
from workflows.envs.config import START_INSIDE_TOP
from workflows.envs.env import ScrapeEnv
from workflows.scraping.params import ScrapeParams
from workflows.scraping.procedure import ScrapingRun
from workflows.scraping.protocol import CommandQueue, Sink
from workflows.scraping.robot import SimulatedScrapingRobot
from workflows.scripted import ScriptedScraper
from workflows.training.artifacts import atomic_write_text
from workflows.training.evaluation import Policy
from workflows.training.policy import DEFAULT_POLICY, load_policy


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
    path = DEFAULT_POLICY if params.policy == "default" else Path(params.policy)
    return load_policy(path).for_env(robot.env)


def with_telemetry(sink: Sink | None, telemetry: Sink, robot: SimulatedScrapingRobot) -> Sink:
    """Every message to ``sink`` and to ``telemetry``; telemetry frames also carry the pass's goal
    (world frame, m), which viewers draw and the protocol does not send."""

    def send(msg: dict[str, Any]) -> None:
        if sink is not None:
            sink(msg)
        if msg["type"] == "telemetry" and robot.env.task.goal is not None:
            msg = {**msg, "goal": [round(float(x), 6) for x in robot.env.task.goal]}
        telemetry(msg)

    return send


def run_scrape(
    params: ScrapeParams,
    out_dir: Path | None = None,
    sink: Sink | None = None,
    commands: CommandQueue | None = None,
    telemetry_every: int = 1,
    telemetry: Sink | None = None,
) -> dict[str, Any]:
    """Run the whole procedure; the summary also goes to ``out_dir/summary.json``.

    ``telemetry`` (e.g. a Rerun recorder's or a viser view's non-blocking ``sink``) gets every
    message too, telemetry frames with the pass's goal added.
    """
    robot = make_robot(params)
    policy = make_policy(params, robot)
    if telemetry is not None:
        sink = with_telemetry(sink, telemetry, robot)
    run = ScrapingRun(params, robot, policy, sink=sink, commands=commands, telemetry_every=telemetry_every)
    try:
        summary = run.run()
    finally:
        robot.env.close()
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=2))
    return summary
