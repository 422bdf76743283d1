"""Environment steps per second of scrapelab/PandaScrape-v0, against two references measured in the same run.

- ``raw``: pybullet alone stepping the same scene (arm, scraper, vial) through the same motion, at the
  same 20 substeps per control step: the joint targets the environment commanded are replayed with
  ``setJointMotorControlArray`` and ``stepSimulation``. The gap to it is the environment's own overhead
  (inverse kinematics, contact reading, powder, reward, observation, gymnasium wrappers).
- ``PandaReach-v3``: panda-gym's reach task through ``gymnasium.make``, also 20 substeps.

The three are timed in interleaved rounds and the ratios are taken per round (this machine is shared
and noisy); the median over rounds is reported.

    python benchmarks/env_steps.py --rounds 7 --steps 1000
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from functools import partial

import gymnasium as gym
import numpy as np
import panda_gym  # noqa: F401  (registers PandaReach-v3)
import pybullet

import workflows.envs.registration  # noqa: F401  (registers the scrapelab ids)
from workflows.scripted import ScriptedScraper


def record_actions(steps: int) -> list[tuple[int, list[np.ndarray]]]:
    """Scripted scraping episodes (seed, actions): realistic motion with wall contact."""
    env = gym.make("scrapelab/PandaScrape-v0")
    controller = ScriptedScraper(env.unwrapped.spec_)  # type: ignore[attr-defined]
    episodes, total, seed = [], 0, 0
    while total < steps:
        obs, _ = env.reset(seed=seed)
        actions = []
        done = False
        while not done:
            action, _ = controller.predict(obs)
            actions.append(action)
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        episodes.append((seed, actions))
        total += len(actions)
        seed += 1
    env.close()
    return episodes


def time_env(env: gym.Env, episodes: list[tuple[int, list[np.ndarray]]]) -> tuple[float, list[list[np.ndarray]]]:
    """Steps per second replaying the episodes; also returns the joint targets each step commanded."""
    targets: list[list[np.ndarray]] = []
    steps = 0
    elapsed = 0.0
    robot = env.unwrapped.robot  # type: ignore[attr-defined]
    for seed, actions in episodes:
        env.reset(seed=seed)
        episode_targets = []
        start = time.perf_counter()
        for action in actions:
            env.step(action)
            episode_targets.append(robot.joint_targets)
        elapsed += time.perf_counter() - start
        steps += len(actions)
        targets.append(episode_targets)
    return steps / elapsed, targets


def time_raw(env: gym.Env, episodes: list[tuple[int, list[np.ndarray]]], targets: list[list[np.ndarray]]) -> float:
    """Steps per second of bare pybullet replaying the same joint targets in the same scene."""
    sim = env.unwrapped.sim  # type: ignore[attr-defined]
    robot = env.unwrapped.robot  # type: ignore[attr-defined]
    # The fastest path pybullet offers: module functions bound to the client id (no BulletClient).
    cid = sim.physics_client._client
    step_simulation = partial(pybullet.stepSimulation, physicsClientId=cid)
    motor_control = partial(pybullet.setJointMotorControlArray, physicsClientId=cid)
    body, joints, forces = robot.body_id, robot.joint_indices.tolist(), robot.joint_forces.tolist()
    steps, elapsed = 0, 0.0
    for (seed, _), episode_targets in zip(episodes, targets, strict=True):
        env.reset(seed=seed)
        start = time.perf_counter()
        for target in episode_targets:
            motor_control(body, joints, pybullet.POSITION_CONTROL, targetPositions=target.tolist(), forces=forces)
            for _ in range(sim.n_substeps):
                step_simulation()
        elapsed += time.perf_counter() - start
        steps += len(episode_targets)
    return steps / elapsed


def time_reach(env: gym.Env, steps: int) -> float:
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, 3)).astype(np.float32)
    env.reset(seed=0)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--steps", type=int, default=1000, help="control steps per measurement")
    args = parser.parse_args()

    episodes = record_actions(args.steps)
    scrape = gym.make("scrapelab/PandaScrape-v0")
    reach = gym.make("PandaReach-v3")
    n_steps = sum(len(a) for _, a in episodes)
    rows = []
    for _ in range(args.rounds):
        env_rate, targets = time_env(scrape, episodes)
        raw_rate = time_raw(scrape, episodes, targets)
        reach_rate = time_reach(reach, n_steps)
        rows.append({"scrape": env_rate, "raw": raw_rate, "reach": reach_rate})
    result = {
        "machine": f"{platform.machine()} {platform.processor() or ''} {platform.python_version()}".strip(),
        "steps_per_round": n_steps,
        "rounds": args.rounds,
        "scrape_steps_per_s": statistics.median(r["scrape"] for r in rows),
        "raw_steps_per_s": statistics.median(r["raw"] for r in rows),
        "reach_steps_per_s": statistics.median(r["reach"] for r in rows),
        "scrape_over_raw": statistics.median(r["scrape"] / r["raw"] for r in rows),
        "scrape_over_reach": statistics.median(r["scrape"] / r["reach"] for r in rows),
    }
    print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in result.items()}, indent=2))


if __name__ == "__main__":
    main()
