import gymnasium as gym
import numpy as np
import pytest

import workflows.envs.registration  # noqa: F401  (registers the environments)
from workflows.scripted import ScriptedScraper


@pytest.fixture
def make_env():
    envs = []

    def _make(env_id: str = "scrapelab/PandaScrape-v0", **kwargs):
        env = gym.make(env_id, **kwargs)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close()


def run_scripted(env, seed: int, max_steps: int = 50):
    """One scripted episode; returns the list of (obs, reward, terminated, info) after each step."""
    controller = ScriptedScraper(env.unwrapped.spec_)
    obs, _ = env.reset(seed=seed)
    trace = []
    for _ in range(max_steps):
        action, _ = controller.predict(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        trace.append((obs, reward, terminated, info, np.asarray(action)))
        if terminated or truncated:
            break
    return trace


@pytest.fixture(scope="session")
def playwright():
    """One Playwright for the whole session: its sync API refuses a second one while one runs, and
    the dashboard's, the viewers' and the API docs' browsers live side by side."""
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as running:
        yield running
