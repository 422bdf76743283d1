"""Evaluate a policy on K episodes with the deterministic policy: success rate and mean return."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np


class Policy(Protocol):
    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[np.ndarray, Any]: ...


class EpisodeObserver(Protocol):
    """Watches evaluation episodes as they run (telemetry: ``workflows.telemetry.EvaluationFeed``)."""

    def on_reset(self, env: gym.Env, episode: int, seed: int) -> None: ...

    def on_step(self, env: gym.Env, reward: float, info: dict[str, Any]) -> None: ...

    def on_episode_end(self, env: gym.Env, result: dict[str, Any]) -> None: ...


@dataclass
class EvalResult:
    success_rate: float
    mean_return: float
    mean_length: float
    episodes: int
    per_episode: list[dict[str, Any]] = field(default_factory=list)

    def as_dict(self, with_episodes: bool = False) -> dict[str, Any]:
        data = asdict(self)
        if not with_episodes:
            data.pop("per_episode")
        return data


def evaluate(
    policy: Policy, env: gym.Env, episodes: int, seed: int = 10_000, observer: EpisodeObserver | None = None
) -> EvalResult:
    """Run ``episodes`` episodes with seeds ``seed, seed+1, ...`` (the same set at every evaluation)."""
    per_episode = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        if observer is not None:
            observer.on_reset(env, episode, seed + episode)
        total, length, done = 0.0, 0, False
        info: dict[str, Any] = {}
        while not done:
            action, _ = policy.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            length += 1
            done = terminated or truncated
            if observer is not None:
                observer.on_step(env, float(reward), info)
        per_episode.append(
            {
                "seed": seed + episode,
                "success": bool(info.get("is_success", False)),
                "return": total,
                "length": length,
                "powder_removed": 1.0 - float(info.get("powder_remaining", 1.0)),
            }
        )
        if observer is not None:
            observer.on_episode_end(env, per_episode[-1])
    return EvalResult(
        success_rate=float(np.mean([e["success"] for e in per_episode])),
        mean_return=float(np.mean([e["return"] for e in per_episode])),
        mean_length=float(np.mean([e["length"] for e in per_episode])),
        episodes=episodes,
        per_episode=per_episode,
    )
