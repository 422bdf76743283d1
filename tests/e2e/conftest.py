"""The dashboard in a real headless Chromium against a real service (uvicorn on loopback, real
worker processes), driven with Playwright. Screenshots of every page go to
test-artifacts/screenshots/."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from server.telemetry import free_port
from tests.server.conftest import TOKENS, Api, make_settings, serving

playwright_api = pytest.importorskip("playwright.sync_api")
# Waits, not timed assertions: what a page shows once it has loaded, on a 2-core machine that also
# runs the service, its workers and Chromium (the defaults, 5 s, were missed there under load).
playwright_api.expect.set_options(timeout=30_000)

CHROMIUM = "/usr/bin/chromium"  # Debian's (.ci/run installs it), not a Playwright download
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
SCREENSHOTS = Path(__file__).resolve().parents[2] / "test-artifacts" / "screenshots"
# The training job the learning-curves tests look at, trained when the service starts: 2 seeds, a
# few evaluations, small enough for a CPU in seconds.
SHORT_EXPERIMENT: dict[str, Any] = {
    "algo": "sac",
    "preset": "cpu",
    "steps": 700,
    "seeds": [0, 1],
    "eval": {"every": 250, "episodes": 2},
}


class Service:
    def __init__(self, url: str, api: Api) -> None:
        self.url = url
        self.api = api
        self.experiment_id = ""


@pytest.fixture(scope="package")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    settings = make_settings(
        tmp_path_factory.mktemp("e2e") / "data",
        max_concurrent_jobs=4,
        # The live viewers too, as a chemist gets them: Rerun's web viewer, viser views and replays.
        rerun_viewer=True,
        viser_view=True,
        rerun_grpc_port=free_port(),
        rerun_web_port=free_port(),
        port=free_port(),
        # Worker processes, as a chemist's service runs them (the tests of the service's logic use
        # the inline executor).
        executor="local",
    )
    with serving(settings) as url, httpx.Client(base_url=url, timeout=30) as client:
        service = Service(url, Api(client, settings))  # type: ignore[arg-type]  # httpx.Client has the same calls
        service.experiment_id = service.api.submit("train", SHORT_EXPERIMENT)["id"]
        # Trained once, before the pages are looked at: no training shares the cores with them.
        service.api.wait(service.experiment_id, "succeeded", timeout=900)
        yield service


def launch_chromium(playwright: Any, args: list[str]) -> Any:
    """Debian's Chromium, from the session's one Playwright (skips the test where it is missing)."""
    if not Path(CHROMIUM).exists():
        pytest.skip("no chromium: install Debian's chromium (.ci/run does)")
    return playwright.chromium.launch(executable_path=CHROMIUM, args=args)


@pytest.fixture(scope="session")
def browser(playwright: Any) -> Iterator[Any]:
    browser = launch_chromium(playwright, CHROMIUM_ARGS)
    yield browser
    browser.close()


@pytest.fixture
def page(browser: Any, service: Service) -> Iterator[Any]:
    yield from dashboard_tab(browser, service.url)


def dashboard_tab(browser: Any, url: str) -> Iterator[Any]:
    """A fresh tab (no token: not signed in) on a laptop-sized window; JavaScript errors and
    whatever the Content-Security-Policy blocks fail the test."""
    context = browser.new_context(base_url=url, viewport={"width": 1280, "height": 900})
    context.set_default_timeout(30_000)
    errors: list[str] = []
    watch_content_security_policy(context, errors)
    page = context.new_page()
    page.on("pageerror", lambda err: errors.append(str(err)))
    yield page
    context.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


def watch_content_security_policy(context: Any, errors: list[str]) -> None:
    """Whatever the dashboard's Content-Security-Policy blocks (a script, a style, a viewer's frame)
    lands in ``errors``: the policy must break nothing the dashboard does."""
    context.expose_binding("cspViolation", lambda _source, text: errors.append(f"blocked by the CSP: {text}"))
    context.add_init_script(
        "if (window === window.top) document.addEventListener('securitypolicyviolation', (e) => window.cspViolation("
        "`${e.effectiveDirective}: ${e.blockedURI || 'inline'} at ${e.sourceFile}:${e.lineNumber}`));"
    )


def sign_in_as(page: Any, role: str) -> None:
    """Skip the sign-in dialog (tested on its own): the token where the dashboard keeps it."""
    # Only in the dashboard itself: embedded viewers (iframes) may not touch its storage.
    saved = f"JSON.stringify({{token: {TOKENS[role]!r}, until: Date.now() + 3600000}})"  # as api.js keeps it
    page.add_init_script(f"if (window === window.top) localStorage.setItem('scrapelab.token', {saved})")


def screenshot(page: Any, name: str) -> None:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    # An artifact for people, not an assertion: a page with live WebGL frames may take long to
    # capture on a loaded machine (software rendering), so its bound is generous.
    page.screenshot(path=str(SCREENSHOTS / f"{name}.png"), full_page=True, timeout=180_000)
