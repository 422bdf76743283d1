"""A finished run's 3D replay is a process of a few hundred MB: it ends once no browser has been
connected for SCRAPELAB_REPLAY_IDLE_S, stays while one watches, and starts again when asked for."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import msgspec
import pytest
import viser
from viser._messages import ViewerCameraMessage
from websockets.sync.client import connect
from websockets.sync.connection import Connection
from websockets.typing import Subprotocol

from server.viewer_processes import PROCESS_DIR, Identity, holders
from tests.server.conftest import (
    SMALL_SCRAPE,
    Api,
    auth,
    kill_leftover_workers,
    make_settings,
    running_service,
    wait_for,
)

# A replay's process that ends when nobody watches it.
pytestmark = pytest.mark.process

IDLE_S = 4.0


@pytest.fixture
def api(tmp_path: Path) -> Iterator[Api]:
    settings = make_settings(tmp_path / "data", replay_idle_s=IDLE_S)
    try:
        with running_service(settings) as found:
            yield found
    finally:
        kill_leftover_workers(settings)


@contextmanager
def watching(port: int) -> Iterator[Connection]:
    """A browser's side of viser's protocol: its protocol name, then its camera. viser counts a
    client as connected only from its first camera message (a bare websocket is not one)."""
    protocol = Subprotocol(f"viser-v{viser.__version__}")
    # Read as fast as it comes (no bound on the queue, as a browser): a reader that falls behind
    # stops reading the socket, and a pong queued behind the scene it is sent is never seen.
    with connect(
        f"ws://127.0.0.1:{port}/", subprotocols=[protocol], open_timeout=10, max_size=None, max_queue=None
    ) as ws:
        camera = ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0),
            position=(0.0, -1.0, 0.5),
            fov=1.0,
            near=0.01,
            far=100.0,
            image_height=480,
            image_width=640,
            look_at=(0.0, 0.0, 0.0),
            up_direction=(0.0, 0.0, 1.0),
        )
        ws.send(msgspec.msgpack.encode(camera.as_serializable_dict()))
        yield ws


def replay_port(api: Api, job_id: str) -> int:
    redirect = api.client.get(f"/api/jobs/{job_id}/viser", follow_redirects=False, headers=auth("viewer"))
    assert redirect.status_code == 307, redirect.text
    return int(redirect.headers["location"].rstrip("/").rsplit(":", 1)[1])


def replay_process(port: int) -> Identity:
    found = holders(port)
    assert found, f"nothing listens on the replay's port {port}"
    (process,) = found
    return process


def open_replay(api: Api, job_id: str) -> tuple[int, Identity]:
    port = replay_port(api, job_id)
    assert httpx.get(f"http://127.0.0.1:{port}/", timeout=10).status_code == 200
    return port, replay_process(port)


def test_an_unwatched_replay_ends_a_watched_one_stays_and_it_starts_again_on_demand(api: Api) -> None:
    submitted = [api.submit("scrape", SMALL_SCRAPE) for _ in range(2)]
    job, beside = (api.wait(found["id"], "succeeded") for found in submitted)
    records = api.settings.data_dir / PROCESS_DIR

    port = replay_port(api, job["id"])
    # A browser on it at once, as the dashboard's page does: the replay stays past its idle time.
    # (It is looked up among the processes only once watched: under load that scan of /proc can
    # take longer than the idle time.)
    with watching(port) as ws:
        first = replay_process(port)
        # Another run's replay, started after this one and never watched: once it has ended for
        # being idle, the watched one has been up longer than the idle time.
        # (Its pid file, written as it starts, is forgotten once it has gone.)
        replay_port(api, beside["id"])
        unwatched = f"replay-{beside['id']}.*.json"
        assert list(records.glob(unwatched)), "the replay beside it was not recorded as it started"
        wait_for(lambda: not list(records.glob(unwatched)), IDLE_S + 30, "the unwatched replay beside it to end")
        assert first.alive(), "a replay ended while a browser was watching it"
        assert ws.ping().wait(10), "the replay stopped answering the browser watching it"
        assert httpx.get(f"http://127.0.0.1:{port}/", timeout=10).status_code == 200
    # Nobody watches now: it ends by itself, and the service forgets it.
    wait_for(lambda: not first.alive(), IDLE_S + 30, "the unwatched replay to end")
    wait_for(lambda: not list(records.glob(f"replay-{job['id']}.*.json")), 20, "its pid file to be forgotten")

    _, again = open_replay(api, job["id"])  # asked for again: a new one
    assert again.pid != first.pid and again.alive()
    assert list(records.glob(f"replay-{job['id']}.*.json"))
    wait_for(lambda: not again.alive(), IDLE_S + 30, "the second replay to end when unwatched too")


def test_replays_are_bounded_the_one_too_many_is_refused_saying_why_and_health_counts_them(tmp_path: Path) -> None:
    """A replay is a process of a few hundred MB: an anonymous page of GETs must not start one per
    run. Beyond SCRAPELAB_MAX_REPLAYS, 503 says how many run and what to do; once one has ended
    (unwatched), the next starts."""
    settings = make_settings(tmp_path / "data", replay_idle_s=IDLE_S, max_replays=1)
    try:
        with running_service(settings) as api:
            first, second = (api.wait(api.submit("scrape", SMALL_SCRAPE)["id"], "succeeded") for _ in range(2))
            replay_port(api, first["id"])
            health = api.client.get("/api/health").json()
            assert (health["replays"], health["max_replays"]) == (1, 1)
            refused = api.client.get(f"/api/jobs/{second['id']}/viser", follow_redirects=False, headers=auth("viewer"))
            assert refused.status_code == 503, refused.text
            assert "1 3D replays are running" in refused.json()["detail"]
            assert "SCRAPELAB_MAX_REPLAYS=1" in refused.json()["detail"]
            assert api.client.get("/api/health").json()["replays"] == 1  # nothing started for it
            # Unwatched, the first ends by itself: then the second may start.
            wait_for(lambda: api.client.get("/api/health").json()["replays"] == 0, IDLE_S + 30, "the first to end")
            replay_port(api, second["id"])
    finally:
        kill_leftover_workers(settings)
