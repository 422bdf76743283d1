"""Recordings and live viewers of jobs run by the service: the .rrd among a job's files, the Rerun
web viewer and viser view links of the job record, a finished run's replay, the repair of a
recording whose writer was killed, and Rerun's usage analytics, off."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
import urllib.request
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest
from rerun.chunk import RrdReader

from server.models import Job
from server.rerun_command import RERUN, rerun_environ
from server.settings import Settings
from server.telemetry import (
    PARTIAL_RECORDING,
    RECORDING,
    RERUN_VIEWER_PATH,
    LiveViewers,
    finalize_recording,
    free_port,
)
from tests.server.conftest import (
    SMALL_SCRAPE,
    STUCK_SCRAPE,
    TOKEN_SETTING,
    Api,
    auth,
    kill_leftover_workers,
    make_settings,
    running_service,
    wait_for,
    worker_pid,
)
from tests.telemetry.conftest import record_and_kill, rerun_env, static_entities, temporal_rows, tiny_params
from workflows.scraping.runner import run_scrape
from workflows.telemetry import RerunRecorder, ScrapeScene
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


def test_a_scraping_job_is_reported_done_only_once_its_recording_is_complete(tmp_path: Path) -> None:
    settings = make_settings(tmp_path / "data", viser_view=True, port=free_port())
    try:
        with running_service(settings) as api:
            job_id = api.submit("scrape", SMALL_SCRAPE)["id"]
            recording = settings.jobs_dir.resolve() / job_id / RECORDING
            snapshot = tmp_path / "at-succeeded.rrd"
            deadline = time.monotonic() + 90
            while (job := api.job(job_id))["state"] != "succeeded":
                assert job["state"] not in ("failed", "aborted") and time.monotonic() < deadline, job
                time.sleep(0.02)
            snapshot.write_bytes(recording.read_bytes())  # as the file is when the job is first seen done
            assert job["exit_code"] is None  # the worker is still closing its live views
            verified = _verify(snapshot, tmp_path)
            assert verified.returncode == 0, verified.stderr[-2000:]  # footer and all
            assert temporal_rows(snapshot)[paths.FORCE] == job["result"]["control_steps"]
    finally:
        kill_leftover_workers(settings)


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


@pytest.mark.process  # the live viewers' and the replay's processes
def test_a_running_job_links_its_live_viewers_and_a_finished_one_its_replay(tmp_path) -> None:  # type: ignore[no-untyped-def]
    settings: Settings = make_settings(
        tmp_path / "data", rerun_viewer=True, viser_view=True, rerun_grpc_port=free_port(), rerun_web_port=free_port()
    )
    with running_service(settings) as api:
        job = api.submit("scrape", STUCK_SCRAPE)
        waiting = api.wait(job["id"], "needs_attention")
        viewers = waiting["viewers"]
        # The web viewer bundled with rerun-sdk, through the service, on the live gRPC stream.
        link = urlsplit(viewers["rerun"])
        assert link.port == settings.port and link.path == RERUN_VIEWER_PATH
        assert link.query.startswith(f"url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{settings.rerun_grpc_port}")
        page = api.client.get(f"{link.path}?{link.query}")
        assert page.status_code == 200 and b"re_viewer.js" in page.content
        policy = dict(d.split(" ", 1) for d in page.headers["content-security-policy"].split("; "))
        assert policy["connect-src"].split() == [
            "'self'",
            f"http://127.0.0.1:{settings.port}",
            f"http://localhost:{settings.port}",
            f"http://127.0.0.1:{settings.rerun_grpc_port}",
        ]  # nothing else: not tel.rerun.io, where the viewer sends usage events
        assert api.client.get(f"{RERUN_VIEWER_PATH}re_viewer_bg.wasm").headers["content-type"] == "application/wasm"
        assert _answers(viewers["viser"])  # the run's own 3D view
        second = httpx.get(viewers["viser"], timeout=10)  # a second browser at once
        assert second.status_code == 200
        assert api.post(job["id"], "reset").status_code == 200
        done = api.wait(job["id"], "succeeded")
        assert "recording.rrd" in done["viewers"]["rerun"]  # now the recording, from this service
        # A replay is a process: started for a signed-in reader only, never for an anonymous one.
        anonymous = api.client.get(f"/api/jobs/{job['id']}/viser", follow_redirects=False)
        assert anonymous.status_code == 401 and "sign in to replay this run" in anonymous.json()["detail"]
        assert api.client.get("/api/health").json()["replays"] == 0
        redirect = api.client.get(f"/api/jobs/{job['id']}/viser", follow_redirects=False, headers=auth("viewer"))
        assert redirect.status_code == 307
        assert _answers(redirect.headers["location"])  # the replay, with its time slider
        again = api.client.get(f"/api/jobs/{job['id']}/viser", follow_redirects=False)  # anonymous: the one running
        assert again.headers["location"] == redirect.headers["location"]  # one replay per run, reused
        other = api.wait(api.submit("evaluate", {"episodes": 1})["id"], "succeeded")
        assert api.client.get(f"/api/jobs/{other['id']}/viser", follow_redirects=False).status_code == 409


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:  # gone meanwhile
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def _uses_tcp(pid: int) -> bool:
    """Whether process ``pid`` holds a TCP socket (a live view does: viser listens, the live Rerun
    stream connects to the service's viewer; the recorder writes a file only)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        with contextlib.suppress(OSError):
            target = os.readlink(fd)
            if target.startswith("socket:["):
                inodes.add(target[len("socket:[") : -1])
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(OSError):
            for line in Path(table).read_text().splitlines()[1:]:
                if line.split()[9] in inodes:
                    return True
    return False


@pytest.mark.process  # the worker's live viewers, held stopped
def test_a_run_whose_live_views_hang_ends_by_itself_with_its_recording_whole(tmp_path: Path) -> None:
    """A successful run's worker exits on its own, without the supervisor's SIGTERM, whatever its
    live views do: here both (the live Rerun stream and the viser view) are held stopped, as a
    loaded machine can hold a viewer that is still starting, or as a viewer hangs. Only a preview is
    lost: the recording holds every control step."""
    settings: Settings = make_settings(
        tmp_path / "data", rerun_viewer=True, viser_view=True, rerun_grpc_port=free_port(), rerun_web_port=free_port()
    )
    try:
        _live_views_held_stopped(settings, tmp_path)
    finally:
        kill_leftover_workers(settings)  # and their children, stopped or not, if the test failed


def _live_views_held_stopped(settings: Settings, tmp_path: Path) -> None:
    with running_service(settings) as api:
        job = api.wait(api.submit("scrape", STUCK_SCRAPE)["id"], "needs_attention")
        worker = worker_pid(job, settings)
        children = _children(worker)
        live = wait_for(
            lambda: (found := [pid for pid in children if _uses_tcp(pid)]) and len(found) == 2 and found,
            120,
            "the live views' sockets",
        )
        assert len(children) == 3, children  # the recorder and two live views
        for pid in live:
            os.kill(pid, signal.SIGSTOP)
        assert api.post(job["id"], "reset").status_code == 200
        api.wait(job["id"], "succeeded")
        # Generous: the worker's own bound on its views is what counts, not the machine's speed.
        events = wait_for(
            lambda: (seen := api.events(job["id"])) and "worker_exited" in {e["kind"] for e in seen} and seen,
            300,
            "the worker's exit",
        )
        assert not [e for e in events if e["kind"] == "signal"], events  # it exited by itself
        done = api.job(job["id"])
        assert done["exit_code"] == 0
        assert not [pid for pid in live if Path(f"/proc/{pid}").exists()]  # stopped by the worker, not left behind
        recording = settings.jobs_dir.resolve() / job["id"] / RECORDING
        assert _verify(recording, tmp_path).returncode == 0
        assert temporal_rows(recording)[paths.FORCE] == done["result"]["control_steps"]


def _verify(path: Path, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [RERUN, "rrd", "verify", path], env=rerun_env(tmp_path), capture_output=True, text=True, timeout=120
    )


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the killed original, read back for comparison
def test_a_recording_cut_short_by_a_kill_is_repaired_once_the_job_has_ended(tmp_path: Path) -> None:
    run_dir = tmp_path / "job"
    run_dir.mkdir()
    recording = run_dir / RECORDING
    step, flushed = record_and_kill(recording)
    original = recording.read_bytes()
    assert "footer" in _verify(recording, tmp_path).stderr.lower()  # as the kill left it

    note = finalize_recording(run_dir)

    assert note is not None and "repaired" in note and "chunks kept" in note and PARTIAL_RECORDING in note
    verified = _verify(recording, tmp_path)
    assert verified.returncode == 0, verified.stderr
    rows = temporal_rows(recording)
    assert flushed <= rows[paths.FORCE] <= step  # every frame flushed before the kill is still there
    try:
        decoded = temporal_rows(run_dir / PARTIAL_RECORDING)
    except RuntimeError as err:
        # The kill tore its last message: Rerun's reader then refuses the whole file, and the repair's
        # "every frame flushed" above is the measure (a kill lands mid-message now and then).
        assert "exceeds file size" in str(err), err
    else:
        assert rows == decoded  # and all else that decoded
    assert f"{paths.ROBOT}/visual_geometries/panda_link1/visual_0" in static_entities(recording)
    assert RrdReader(recording).blueprints()  # the layout, too
    assert (run_dir / PARTIAL_RECORDING).read_bytes() == original
    assert finalize_recording(run_dir) is None  # once repaired, it is fine


def test_a_complete_absent_or_unreadable_recording_is_left_as_it_is(tmp_path: Path) -> None:
    run_dir = tmp_path / "job"
    run_dir.mkdir()
    assert finalize_recording(run_dir) is None  # no recording at all (a job that failed at once)

    recorder = RerunRecorder(run_dir / RECORDING, scene=ScrapeScene.for_run(tiny_params()))
    run_scrape(tiny_params(), telemetry=recorder.sink)
    recorder.close()
    complete = (run_dir / RECORDING).read_bytes()
    assert finalize_recording(run_dir) is None
    assert (run_dir / RECORDING).read_bytes() == complete and not (run_dir / PARTIAL_RECORDING).exists()

    (run_dir / RECORDING).write_bytes(b"not a recording" * 100)
    note = finalize_recording(run_dir)
    assert note is not None and note.startswith("recording is partial: nothing in it decodes")
    assert (run_dir / RECORDING).read_bytes() == b"not a recording" * 100  # nothing better to put there
    (run_dir / RECORDING).write_bytes(b"")
    assert finalize_recording(run_dir) == "recording is empty: its writer died before writing any of it"
    assert sorted(p.name for p in run_dir.iterdir()) == [RECORDING]  # no temporary file left behind
    (run_dir / RECORDING).unlink()
    (run_dir / "seed_3").mkdir()  # an experiment: a recording per seed
    (run_dir / "seed_3" / RECORDING).write_bytes(b"")
    assert finalize_recording(run_dir) == "seed_3: recording is empty: its writer died before writing any of it"


def test_rerun_runs_with_its_usage_analytics_off(tmp_path: Path) -> None:
    home = tmp_path / "home"
    home.mkdir()
    env = {**rerun_environ(tmp_path / "config"), "HOME": str(home), "XDG_DATA_HOME": str(home / "data")}
    shown = subprocess.run([RERUN, "analytics", "config"], env=env, capture_output=True, text=True, timeout=60)
    config = json.loads(shown.stdout)
    assert config["analytics_enabled"] is False  # what rerun itself reads
    assert config["config_file_path"] == str(tmp_path / "config" / "rerun" / "analytics.json")
    assert "Welcome to Rerun" not in shown.stderr  # not a first start, which would turn them on
    subprocess.run([RERUN, "rrd", "stats", "--no-decode", "/dev/null"], env=env, capture_output=True, timeout=60)
    assert not list(home.rglob("*")) and not Path(config["data_dir_path"]).exists()  # no usage event kept to send


def test_every_process_the_service_starts_gets_rerun_s_analytics_off(tmp_path: Path) -> None:
    viewers = LiveViewers(Settings(data_dir=tmp_path / "data", api_tokens=TOKEN_SETTING, viser_view=False))
    job = Job(id="j1", kind="scrape", run_dir=str(tmp_path / "data" / "jobs" / "j1"))
    env = viewers.worker_env(job)  # a worker, and its telemetry processes, inherit it
    settings = Path(env["XDG_CONFIG_HOME"]) / "rerun" / "analytics.json"
    assert json.loads(settings.read_text())["analytics_enabled"] is False
    assert env["FORCE_RERUN_ANALYTICS"] == "0"  # an inherited 1 would force them on
