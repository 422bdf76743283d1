"""A finished run's 3D replay is a process of a few hundred MB: it ends once no browser has been
connected for SCRAPELAB_REPLAY_IDLE_S, stays while one watches, and starts again when asked for."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import viser
from websockets.sync.client import connect

from server.viewer_processes import PROCESS_DIR, Identity, holders
from tests.server.conftest import SMALL_SCRAPE, Api, kill_leftover_workers, make_settings, running_service, wait_for

IDLE_S = 4.0


@pytest.fixture
def api(tmp_path: Path) -> Iterator[Api]:
    settings = make_settings(tmp_path / "data", replay_idle_s=IDLE_S)
    try:
        with running_service(settings) as found:
            yield found
    finally:
        kill_leftover_workers(settings)


def open_replay(api: Api, job_id: str) -> tuple[int, Identity]:
    redirect = api.client.get(f"/api/jobs/{job_id}/viser", follow_redirects=False)
    assert redirect.status_code == 307, redirect.text
    port = int(redirect.headers["location"].rstrip("/").rsplit(":", 1)[1])
    assert httpx.get(f"http://127.0.0.1:{port}/", timeout=10).status_code == 200
    (process,) = holders(port) or [None]
    assert process is not None, f"nothing listens on the replay's port {port}"
    return port, process


def test_an_unwatched_replay_ends_a_watched_one_stays_and_it_starts_again_on_demand(api: Api) -> None:
    job = api.wait(api.submit("scrape", SMALL_SCRAPE)["id"], "succeeded")
    records = api.settings.data_dir / PROCESS_DIR

    port, first = open_replay(api, job["id"])
    # A browser on it (viser's own protocol name): the replay stays past its idle time.
    with connect(f"ws://127.0.0.1:{port}/", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10) as ws:
        time.sleep(IDLE_S + 3)
        assert first.alive(), "a replay ended while a browser was watching it"
        ws.ping()
    # Nobody watches now: it ends by itself, and the service forgets it.
    wait_for(lambda: not first.alive(), IDLE_S + 30, "the unwatched replay to end")
    wait_for(lambda: not list(records.glob(f"replay-{job['id']}.*.json")), 20, "its pid file to be forgotten")

    _, again = open_replay(api, job["id"])  # asked for again: a new one
    assert again.pid != first.pid and again.alive()
    assert list(records.glob(f"replay-{job['id']}.*.json"))
    wait_for(lambda: not again.alive(), IDLE_S + 30, "the second replay to end when unwatched too")
