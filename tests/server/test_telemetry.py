"""Recordings and live viewers of jobs run by the service: the .rrd among a job's files, the Rerun
web viewer and viser view links of the job record, and a finished run's replay."""

from __future__ import annotations

import time
import urllib.request

import httpx

from server.settings import Settings
from server.telemetry import free_port
from tests.server.conftest import SMALL_SCRAPE, STUCK_SCRAPE, Api, make_settings, running_service
from tests.telemetry.conftest import temporal_rows
from workflows.telemetry import rerun_layout as paths


def _answers(url: str, timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=2) as response:
                return bool(response.status == 200)
        except OSError:
            time.sleep(0.2)
    return False


def test_a_scraping_job_leaves_a_recording_of_every_control_step(service: Api, tmp_path) -> None:  # type: ignore[no-untyped-def]
    job = service.wait(service.submit("scrape", SMALL_SCRAPE)["id"], "succeeded")
    assert job["viewers"]["recording"] == f"/api/jobs/{job['id']}/recording.rrd"
    assert job["viewers"]["rerun"] is None and job["viewers"]["viser"] is not None  # no live viewer configured
    response = service.client.get(job["viewers"]["recording"])
    assert response.status_code == 200 and response.headers["access-control-allow-origin"] == "*"
    path = tmp_path / "downloaded.rrd"
    path.write_bytes(response.content)
    rows = temporal_rows(path)
    assert rows[paths.FORCE] == job["result"]["control_steps"]  # Fx, Fy, Fz, |F| at every step
    assert "recording.rrd" in {f["path"] for f in service.client.get(f"/api/jobs/{job['id']}/files").json()}


def test_evaluation_and_training_jobs_record_their_episodes(service: Api, tmp_path) -> None:  # type: ignore[no-untyped-def]
    evaluation = service.wait(service.submit("evaluate", {"episodes": 2})["id"], "succeeded")
    length = sum(e["length"] for e in service.client.get(f"/api/jobs/{evaluation['id']}/metrics").json()["episodes"])
    path = tmp_path / "evaluation.rrd"
    path.write_bytes(service.client.get(evaluation["viewers"]["recording"]).content)
    assert temporal_rows(path)[paths.FORCE] == length
    tiny = {"algo": "sac", "steps": 200, "hyperparams": {"learning_starts": 100}, "eval": {"every": 100, "episodes": 1}}
    train = service.wait(service.submit("train", tiny)["id"], "succeeded", timeout=120)
    assert train["viewers"]["recording"] is not None
    path = tmp_path / "training.rrd"
    path.write_bytes(service.client.get(train["viewers"]["recording"]).content)
    assert temporal_rows(path)[paths.FORCE] > 0  # the evaluation episodes, step by step


def test_a_running_job_links_its_live_viewers_and_a_finished_one_its_replay(tmp_path) -> None:  # type: ignore[no-untyped-def]
    settings: Settings = make_settings(
        tmp_path / "data", rerun_viewer=True, viser_view=True, rerun_grpc_port=free_port(), rerun_web_port=free_port()
    )
    with running_service(settings) as api:
        job = api.submit("scrape", STUCK_SCRAPE)
        waiting = api.wait(job["id"], "needs_attention")
        viewers = waiting["viewers"]
        assert f":{settings.rerun_web_port}/?url=rerun%2Bhttp" in viewers["rerun"]  # the live gRPC stream
        assert _answers(viewers["rerun"])  # the web viewer bundled with rerun-sdk, served locally
        assert _answers(viewers["viser"])  # the run's own 3D view
        second = httpx.get(viewers["viser"], timeout=10)  # a second browser at once
        assert second.status_code == 200
        assert api.post(job["id"], "reset").status_code == 200
        done = api.wait(job["id"], "succeeded")
        assert "recording.rrd" in done["viewers"]["rerun"]  # now the recording, from this service
        redirect = api.client.get(f"/api/jobs/{job['id']}/viser", follow_redirects=False)
        assert redirect.status_code == 307
        assert _answers(redirect.headers["location"])  # the replay, with its time slider
        again = api.client.get(f"/api/jobs/{job['id']}/viser", follow_redirects=False)
        assert again.headers["location"] == redirect.headers["location"]  # one replay per run, reused
        other = api.wait(api.submit("evaluate", {"episodes": 1})["id"], "succeeded")
        assert api.client.get(f"/api/jobs/{other['id']}/viser", follow_redirects=False).status_code == 409
