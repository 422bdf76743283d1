"""The Rerun web viewer a job links to, in a real headless Chromium with WebGL (SwiftShader): it
shows the job's recording, or its live stream, and no request of the page leaves this machine.
Rerun's own page would send usage events to tel.rerun.io, ask GitHub for its latest release and
load Google's fonts; the service serves it under a policy that blocks them (server/api/routes/viewer.py)."""

from __future__ import annotations

import io
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest

from server.telemetry import RERUN_VIEWER_PATH, free_port
from tests.e2e.conftest import CHROMIUM_ARGS, SCREENSHOTS, launch_chromium, sign_in_as
from tests.server.conftest import SMALL_SCRAPE, STUCK_SCRAPE, Api, auth, make_settings, serving

Image = pytest.importorskip("PIL.Image")

LOCAL_HOSTS = {"127.0.0.1", "localhost"}
# WebGL without a GPU: ANGLE on SwiftShader, Chromium's software renderer.
WEBGL_ARGS = [arg for arg in CHROMIUM_ARGS if arg != "--disable-gpu"] + [
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
]
MIN_RECORDING = 100_000  # bytes: the run's robot, force traces, powder (an empty recording is a few hundred)
# One screenshot of a WebGL canvas drawn in software waits for a frame: seconds on a busy machine.
SHOT_TIMEOUT_MS = 90_000
LOAD_TIMEOUT_MS = 150_000  # a 43 MB wasm, compiled and run in software on a shared 2-core machine
# The recording the viewer holds, as it would save it (it throws while there is none).
HELD_RECORDING = "() => { try { return window._handle.save_recording().length } catch (e) { return 0 } }"


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    """The service with its live Rerun viewer, on a real port (the links name it)."""
    settings = make_settings(
        tmp_path_factory.mktemp("viewers") / "data",
        rerun_viewer=True,
        viser_view=True,
        rerun_grpc_port=free_port(),
        rerun_web_port=free_port(),
        port=free_port(),
    )
    with serving(settings) as url, httpx.Client(base_url=url, timeout=30) as client:
        yield Api(client, settings)  # type: ignore[arg-type]  # httpx.Client has the same calls


@dataclass
class Runs:
    """The module's two runs, started together once: a finished one and a live one (waiting for
    an operator the whole module long, aborted at its end)."""

    finished: dict[str, Any]
    live: dict[str, Any]

    def __getitem__(self, run: str) -> dict[str, Any]:
        return self.finished if run == "finished" else self.live


@pytest.fixture(scope="module")
def runs(service: Api) -> Iterator[Runs]:
    finished, live = service.submit("scrape", SMALL_SCRAPE), service.submit("scrape", STUCK_SCRAPE)
    try:
        yield Runs(
            service.wait(finished["id"], "succeeded", timeout=300),
            service.wait(live["id"], "needs_attention", timeout=300),
        )
    finally:
        service.post(live["id"], "abort")


@pytest.fixture(scope="module")
def webgl_browser(playwright: Any) -> Iterator[Any]:
    browser = launch_chromium(playwright, WEBGL_ARGS)
    yield browser
    browser.close()


@dataclass
class Watched:
    """What a page asked for: ``sent`` passed its policy (and ``left`` of those, for another
    machine, were stopped here); ``blocked`` are the policy's refusals, as Chromium reports them."""

    sent: list[str] = field(default_factory=list)
    left: list[str] = field(default_factory=list)
    blocked: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


@pytest.fixture
def watched_page(webgl_browser: Any) -> Iterator[tuple[Any, Watched]]:
    context = webgl_browser.new_context(viewport={"width": 1280, "height": 900})
    watched = Watched()

    def route(route: Any) -> None:
        url = route.request.url
        watched.sent.append(url)
        if urlsplit(url).scheme in ("data", "blob") or urlsplit(url).hostname in LOCAL_HOSTS:
            route.continue_()
        else:
            watched.left.append(url)
            route.abort()

    def console(message: Any) -> None:
        if "violates the following Content Security Policy" in message.text:
            watched.blocked.append(message.text.split("'")[1])  # "Connecting to '<url>' violates ..."

    context.route("**/*", route)
    page = context.new_page()
    page.on("console", console)
    page.on("pageerror", lambda err: watched.errors.append(str(err)))
    yield page, watched
    context.close()


def _colours(png: bytes) -> int:
    """How many colours a screenshot has (a blank or one-colour canvas: one or two)."""
    image = Image.open(io.BytesIO(png)).convert("RGB").resize((320, 225))
    return len(image.getcolors(320 * 225))


def _shows_data(page: Any, frame: Any) -> tuple[int, int]:
    """Wait until the viewer holds a recording and draws it; (its bytes, the canvas's colours)."""
    held = colours = 0
    deadline = time.monotonic() + LOAD_TIMEOUT_MS / 1000
    while time.monotonic() < deadline:
        held = frame.evaluate(HELD_RECORDING)
        if held > MIN_RECORDING:
            colours = _colours(frame.locator("#the_canvas_id").screenshot(timeout=SHOT_TIMEOUT_MS))
            if colours > 200:
                break
        page.wait_for_timeout(1_000)  # not time.sleep: the routes above are served meanwhile
    return held, colours


def _assert_stayed_local(watched: Watched) -> None:
    assert watched.sent, "the page asked for nothing?"
    assert not watched.left, f"requests left the machine: {watched.left}"
    hosts = {urlsplit(url).hostname for url in watched.sent if urlsplit(url).scheme.startswith("http")}
    assert hosts <= LOCAL_HOSTS, hosts
    assert not watched.errors, watched.errors


@pytest.mark.parametrize("run", ["finished", "live"])
def test_the_rerun_viewer_shows_a_run_and_nothing_leaves_the_machine(
    service: Api, runs: Runs, watched_page: tuple[Any, Watched], run: str
) -> None:
    page, watched = watched_page
    job = runs[run]
    if run == "finished":
        assert "recording.rrd" in job["viewers"]["rerun"]
    else:  # the gRPC stream of a run waiting for an operator
        assert "rerun%2Bhttp" in job["viewers"]["rerun"]
    link = job["viewers"]["rerun"]
    assert urlsplit(link).path == RERUN_VIEWER_PATH
    page.goto(link)
    held, colours = _shows_data(page, page)
    page.wait_for_timeout(3_000)  # what it sends once it runs, too
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / f"rerun-viewer-{run}.png"))
    assert held > MIN_RECORDING, f"the viewer holds no recording ({held} bytes); policy refusals: {watched.blocked}"
    assert colours > 200, f"the viewer drew nothing much ({colours} colours)"
    _assert_stayed_local(watched)
    # What the policy stopped: the usage events, the update check (and the fonts, in page order).
    assert any(url.startswith("https://tel.rerun.io/") for url in watched.blocked), watched.blocked
    assert any(url.startswith("https://api.github.com/") for url in watched.blocked), watched.blocked


def test_the_dashboard_embeds_the_service_s_viewer(service: Api, runs: Runs, watched_page: tuple[Any, Watched]) -> None:
    page, watched = watched_page
    job = runs.finished
    page.goto(f"{service.client.base_url}/#/jobs/{job['id']}")
    page.get_by_test_id("show-viewers").click()  # the viewers load when asked
    iframe = page.get_by_test_id("iframe-rerun")
    assert iframe.get_attribute("src") == job["viewers"]["rerun"]
    iframe.scroll_into_view_if_needed()  # a lazy frame loads once in view
    frame = iframe.element_handle().content_frame()  # the dashboard's policy and the viewer's let it in
    frame.wait_for_load_state("load")
    held, _colours_drawn = _shows_data(page, frame)
    assert held > MIN_RECORDING, f"the embedded viewer holds no recording; policy refusals: {watched.blocked}"
    _assert_stayed_local(watched)


def _focused(page: Any) -> str:
    return page.evaluate("() => document.activeElement?.dataset?.testid || document.activeElement?.tagName || ''")  # type: ignore[no-any-return]


def _tab_to(page: Any, testid: str, presses: int = 40) -> bool:
    """Tab from the start of the page until ``testid`` has the focus (False: never reached)."""
    page.evaluate("() => { document.activeElement?.blur(); window.scrollTo(0, 0) }")
    for _ in range(presses):
        page.keyboard.press("Tab")
        if _focused(page) == testid:
            return True
    return False


def _non_background(png: bytes) -> float:
    """The share of a screenshot's central region that differs from its corner (the background)."""
    image = Image.open(io.BytesIO(png)).convert("RGB").resize((160, 120))
    background = image.getpixel((2, 2))
    centre = image.crop((40, 20, 120, 100))
    differ = sum(
        1 for pixel in centre.getdata() if sum(abs(a - b) for a, b in zip(pixel, background, strict=True)) > 30
    )
    return differ / (80 * 80)


def test_the_viewers_load_on_demand_and_never_trap_the_keyboard(
    service: Api, runs: Runs, watched_page: tuple[Any, Watched]
) -> None:
    """Defect 1: the Rerun viewer took the focus a second after the page opened, and Tab never left it."""
    page, watched = watched_page
    sign_in_as(page, "operator")
    job = runs.live
    page.goto(f"{service.client.base_url}/#/jobs/{job['id']}")
    banner = page.get_by_test_id("stuck-banner")
    banner.wait_for(timeout=60_000)
    assert page.locator("iframe").count() == 0, "a viewer loaded without being asked"
    assert _tab_to(page, "reset") and _tab_to(page, "abort"), "Reset or Abort cannot be reached by keyboard"

    page.get_by_test_id("show-viewers").click()
    # The pointer comes to rest over the viewer, clicking nothing (as when a live page moves
    # the frame under it): that is no reason to let the viewer take the keyboard.
    box = page.get_by_test_id("iframe-rerun").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    frame = page.frame_locator("[data-testid=iframe-rerun]")
    canvas = frame.locator("#the_canvas_id")
    canvas.wait_for(timeout=LOAD_TIMEOUT_MS)
    deadline = time.monotonic() + LOAD_TIMEOUT_MS / 1000
    while (
        time.monotonic() < deadline and _colours(canvas.screenshot(timeout=SHOT_TIMEOUT_MS)) < 50
    ):  # the viewer runs (and would grab the focus)
        page.wait_for_timeout(1_000)
    assert _focused(page) != "iframe-rerun", "the viewer took the focus by itself"
    assert _tab_to(page, "reset", 60) and _tab_to(page, "abort", 60), (
        "Reset or Abort cannot be reached once the viewer runs"
    )
    # Into the viewer by keyboard, and out again.
    page.get_by_test_id("open-rerun").focus()
    page.keyboard.press("Tab")
    assert _focused(page) == "iframe-rerun"
    page.keyboard.press("Tab")
    assert _focused(page) not in ("iframe-rerun", "BODY"), "Tab does not leave the Rerun viewer"
    page.keyboard.press("Shift+Tab")
    page.keyboard.press("Shift+Tab")
    assert _focused(page) not in ("iframe-rerun", "BODY"), "Shift+Tab does not leave the Rerun viewer"
    assert not watched.errors, watched.errors


@pytest.mark.parametrize("run", ["finished", "live"])
def test_the_viser_view_draws_the_robot(service: Api, runs: Runs, watched_page: tuple[Any, Watched], run: str) -> None:
    page, watched = watched_page
    job = runs[run]
    link = job["viewers"]["viser"]
    assert link, job["viewers"]
    sign_in_as(page, "viewer")  # a replay starts for a signed-in reader
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # a live view starts beside its run (a replay on its first request)
        try:
            if httpx.get(link, follow_redirects=True, timeout=60, headers=auth("viewer")).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        time.sleep(1)
    page.goto(f"{service.client.base_url}/#/jobs/{job['id']}")
    page.get_by_test_id("show-viewers").click()
    iframe = page.get_by_test_id("iframe-viser")
    iframe.scroll_into_view_if_needed()
    frame = page.frame_locator("[data-testid=iframe-viser]")
    frame.locator("canvas").first.wait_for(timeout=LOAD_TIMEOUT_MS)
    share = 0.0
    deadline = time.monotonic() + LOAD_TIMEOUT_MS / 1000
    while time.monotonic() < deadline:
        share = _non_background(frame.locator("canvas").first.screenshot(timeout=SHOT_TIMEOUT_MS))
        if share > 0.02:
            break
        page.wait_for_timeout(1_000)
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    iframe.screenshot(path=str(SCREENSHOTS / f"viser-{run}.png"), timeout=SHOT_TIMEOUT_MS)
    assert share > 0.02, f"the viser view shows no robot ({share:.1%} of its centre differs from the background)"
    assert not watched.left, f"requests left the machine: {watched.left}"
