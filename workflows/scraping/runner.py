"""Build a scraping run from its parameters (simulated robot, chosen policy) and record its results."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym

import workflows  # noqa: F401  (registers the environments)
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


def run_scrape(
    params: ScrapeParams,
    out_dir: Path | None = None,
    sink: Sink | None = None,
    commands: CommandQueue | None = None,
    telemetry_every: int = 1,
) -> dict[str, Any]:
    """Run the whole procedure; the summary also goes to ``out_dir/summary.json``."""
    robot = make_robot(params)
    policy = make_policy(params, robot)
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
