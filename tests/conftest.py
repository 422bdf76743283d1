"""Fixtures every test may use, and the tiers (``tests/support/tiers.py`` says what each means):
``pytest`` runs everything, ``pytest -m fast`` the fast tier."""

import pytest

from tests.support import tiers

# gymnasium, pybullet and the environments are imported by the tests that use them (``make_env``,
# ``run_scripted``, tests/envs/conftest.py), not for every run: ``pytest tests/server/...`` starts
# without the physics.


@pytest.fixture
def make_env():
    import gymnasium as gym

    import workflows.envs.registration  # noqa: F401  (registers the environments)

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
    import numpy as np

    from workflows.scripted import ScriptedScraper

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


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        names = set(getattr(item, "fixturenames", ()))
        for tier, fixtures in tiers.BY_FIXTURE.items():
            if names & fixtures:
                item.add_marker(tier)
        callspec = getattr(item, "callspec", None)
        if callspec is not None and "ray" in callspec.params.values():
            item.add_marker("ray")
        if not any(item.get_closest_marker(tier) for tier in tiers.SLOW):
            item.add_marker("fast")
        item.add_marker(pytest.mark.xdist_group(tiers.worker_group(item)))


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """Before the test's fixtures: the services it starts run jobs as processes if its tier says so."""
    in_processes = any(item.get_closest_marker(tier) for tier in tiers.PROCESS_EXECUTOR_TIERS)
    tiers.default_executor = "local" if in_processes else "inline"
