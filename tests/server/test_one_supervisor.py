"""Supervision that cannot lose a job or start one twice: failed commits, two services on one
store, one winner among operators, a job's end as soon as it is known (issue 12, items 1, 2, 7, 11)."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import threading
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest

from server.settings import Settings
from tests.server.conftest import (
    SMALL_SCRAPE,
    STUCK_SCRAPE,
    Api,
    auth,
    kill_leftover_workers,
    make_settings,
    running_service,
    serving,
    test_database_url,
    wait_for,
    wait_group_gone,
    worker_pid,
)
from tests.server.processes import ServiceProcess

# Services as processes, killed, stopped and restarted; workers killed and frozen.
pytestmark = pytest.mark.process

TERMINAL = {"succeeded", "failed", "aborted"}
ONE_PASS = {"policy": "scripted", "regions": 1, "passes": 1}


def _kinds(events: list[dict[str, Any]]) -> list[str]:
    return [e["kind"] for e in events]


def _ends(events: list[dict[str, Any]]) -> list[str]:
    return [e["data"]["to"] for e in events if e["kind"] == "state" and e["data"]["to"] in TERMINAL]


# -- 1. a failed commit loses nothing --------------------------------------------------------------


@contextlib.contextmanager
def small_filesystem(path: Path, size: str = "24m") -> Iterator[Path]:
    path.mkdir(parents=True, exist_ok=True)
    try:
        command = ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)]
        subprocess.run(command, check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError) as err:
        pytest.skip(f"cannot mount a small filesystem here ({err}): the injected-failure test covers this")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def fill(directory: Path) -> Path:
    """Write a file until the filesystem is full."""
    filler = directory / "filler"
    block = b"\0" * (1 << 16)
    with contextlib.suppress(OSError), open(filler, "wb", buffering=0) as handle:
        while True:
            handle.write(block)
    return filler


def test_a_job_that_ends_while_the_disk_is_full_is_finished_once_space_is_back(tmp_path: Path) -> None:
    if test_database_url():
        pytest.skip("the database is not in the data directory: the injected-failure test covers PostgreSQL")
    with small_filesystem(tmp_path / "small") as small:
        settings = make_settings(small / "data")
        try:
            with running_service(settings) as api:
                job = api.submit("scrape", STUCK_SCRAPE)
                api.wait(job["id"], "needs_attention")
                pid = worker_pid(job, settings)
                filler = fill(small)
                os.kill(pid, signal.SIGKILL)  # the worker dies while nothing can be written
                degraded = wait_for(
                    lambda: (h := api.client.get("/api/health").json())["status"] == "degraded" and h,
                    what="health to say degraded",
                )
                assert any("refuses writes" in p for p in degraded["problems"]), degraded
                assert api.job(job["id"])["state"] == "needs_attention"  # not yet recorded, not lost either
                refused = api.post(job["id"], "abort")
                assert refused.status_code == 503 and "nothing was changed" in refused.json()["detail"]

                filler.unlink()  # space is back: the next tick finishes what the failed ones could not
                done = api.wait(job["id"], "failed", timeout=30)
                assert "killed by SIGKILL" in done["exit_reason"], done["exit_reason"]
                assert _ends(api.events(job["id"])) == ["failed"]
                health = wait_for(lambda: (h := api.client.get("/api/health").json())["status"] == "ok" and h)
                assert health["running_jobs"] == 0
                # the freed slot runs the next job, and only after the dead one was recorded
                assert api.wait(api.submit("scrape", ONE_PASS)["id"], "succeeded")
        finally:
            kill_leftover_workers(settings)


class FlakyCommits:
    """A session factory whose commits fail while ``failing`` is set, as with a dropped connection."""

    def __init__(self, sessions: Any) -> None:
        self.sessions = sessions
        self.failing = threading.Event()
        self.refused = 0

    def __call__(self) -> Any:
        from sqlalchemy.exc import OperationalError

        session = self.sessions()
        commit = session.commit

        def flaky_commit() -> None:
            if self.failing.is_set():
                self.refused += 1
                session.rollback()
                raise OperationalError("COMMIT", {}, ConnectionError("server closed the connection unexpectedly"))
            commit()

        session.commit = flaky_commit
        return session


def test_commits_that_fail_are_retried_and_the_worker_record_stays_the_truth(
    settings: Settings, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="scrapelab.supervisor")
    with running_service(settings) as api:
        supervisor = api.client.app.state.supervisor  # type: ignore[attr-defined]
        flaky = FlakyCommits(supervisor.sessions)
        supervisor.sessions = flaky
        job = api.submit("scrape", SMALL_SCRAPE)
        api.wait(job["id"], "running", until=lambda j: j["heartbeat_at"] is not None)
        flaky.failing.set()
        wait_for(lambda: not worker_alive(job, settings), timeout=90, what="the run to end")
        api.supervised(rounds=3)  # rounds that try to record its end, and are refused
        assert flaky.refused > 0
        assert api.job(job["id"])["state"] == "running"
        health = api.client.get("/api/health").json()
        assert health["status"] == "degraded" and "server closed the connection" in " ".join(health["problems"])
        assert health["running_jobs"] == 1  # its slot stays taken until its end is recorded
        flaky.failing.clear()
        done = api.wait(job["id"], "succeeded", timeout=30)
        assert done["result"]["passes_done"] == 2
        events = api.events(job["id"])
        assert _ends(events) == ["succeeded"] and _kinds(events).count("worker_exited") == 1
        assert api.client.get("/api/health").json()["status"] == "ok"
    # Its end was logged once: when it was recorded, not at each round the store refused.
    ends = [r.getMessage() for r in caplog.records if r.getMessage().startswith(f"job {job['id']} succeeded")]
    assert len(ends) == 1, ends


def worker_alive(job: dict[str, Any], settings: Settings) -> bool:
    """By the worker's own identity file (its record in the store may be behind)."""
    from server.jobs import channel
    from server.jobs.executor import process_start_time

    worker = channel.read_worker_id(settings.jobs_dir.resolve() / job["id"])
    assert worker, f"job {job['id']} has no worker"
    pid, _, start = worker.partition(":")
    return process_start_time(int(pid)) == start


def test_one_bad_record_does_not_stop_the_other_jobs(settings: Settings, caplog: pytest.LogCaptureFixture) -> None:
    with running_service(settings) as api:
        stuck = api.submit("scrape", STUCK_SCRAPE)
        api.wait(stuck["id"], "needs_attention")
        run_dir = settings.jobs_dir.resolve() / stuck["id"]
        (run_dir / "exit.json").write_text('{"state": "exploded", "reason": "a record no scrapelab writes"}')
        with caplog.at_level("ERROR", logger="scrapelab.supervisor"):
            other = api.wait(api.submit("scrape", ONE_PASS)["id"], "succeeded")
            assert other["result"]["passes_done"] == 1
            health = api.client.get("/api/health").json()
            assert health["status"] == "degraded"
            assert any(stuck["id"] in p and "exploded" in p for p in health["problems"]), health
            # once, not on every tick
            assert sum(stuck["id"] in r.getMessage() for r in caplog.records) == 1
        assert api.post(stuck["id"], "abort").status_code == 200  # the run writes its own exit record
        done = api.wait(stuck["id"], "aborted")
        assert done["exit_reason"].startswith("aborted by olive")
        assert api.client.get("/api/health").json()["status"] == "ok"


# -- 2. two services on one store --------------------------------------------------------------------


# Submitted at once to two services on one store; the active one is killed once KILLED_AFTER have
# ended: some done, some running (3 at a time), most still queued.
JOBS = 16
KILLED_AFTER = 5


def test_two_services_on_one_store_run_every_job_exactly_once(tmp_path: Path) -> None:
    data_dir = tmp_path / "data"
    database_url = test_database_url()
    first = ServiceProcess(data_dir, tmp_path / "first.log", database_url, max_concurrent_jobs=3).start()
    second = None
    try:
        assert first.health()["supervisor"] == "active"
        second = ServiceProcess(data_dir, tmp_path / "second.log", database_url, max_concurrent_jobs=3).start()
        standby = second.health()
        assert standby["supervisor"] == "standby" and f"pid {first.process.pid}" in standby["supervisor_holder"]  # type: ignore[union-attr]

        def submit(index: int) -> str:
            service = (first, second)[index % 2]
            response = httpx.post(
                f"{service.url}/api/jobs",
                json={"kind": "scrape", "params": ONE_PASS},
                headers=auth("operator"),
                timeout=30,  # JOBS writes at once to one SQLite store, on a small machine
            )
            assert response.status_code == 201, response.text
            return str(response.json()["id"])

        with ThreadPoolExecutor(8) as pool:  # all at once, to both
            ids = list(pool.map(submit, range(JOBS)))
        assert len(set(ids)) == JOBS

        def ended() -> int:
            jobs = httpx.get(f"{second.url}/api/jobs", params={"limit": 100}, timeout=10).json()["items"]
            return sum(j["state"] in TERMINAL for j in jobs)

        wait_for(lambda: ended() >= KILLED_AFTER, timeout=300, what=f"{KILLED_AFTER} jobs to end")
        first.kill()  # the active one dies mid-way: the standby takes over its workers and queue
        wait_for(lambda: second.health()["supervisor"] == "active", timeout=30, what="the standby to take over")
        try:
            wait_for(lambda: ended() == JOBS, timeout=600, what="every job to end")
        except AssertionError:
            jobs = httpx.get(f"{second.url}/api/jobs", params={"limit": 100}, timeout=10).json()["items"]
            unfinished = {
                j["id"]: (j["state"], _kinds(httpx.get(f"{second.url}/api/jobs/{j['id']}/events", timeout=10).json()))
                for j in jobs
                if j["state"] not in TERMINAL
            }
            raise AssertionError(f"jobs that never ended: {unfinished}\n{second.output()[-3000:]}") from None

        for job_id in ids:
            job = httpx.get(f"{second.url}/api/jobs/{job_id}").json()
            events = httpx.get(f"{second.url}/api/jobs/{job_id}/events").json()
            kinds = Counter(_kinds(events))
            assert job["state"] == "succeeded", (job_id, job["exit_reason"])
            assert kinds["worker_started"] == 1, (job_id, kinds)  # launched once
            assert _ends(events) == ["succeeded"], (job_id, events)  # ended once
            assert kinds["stuck"] == 0 and kinds["submitted"] == 1
            lines = (data_dir / "jobs" / job_id / "messages.jsonl").read_text().splitlines()
            results = [m for m in map(json.loads, lines) if m["type"] == "result" and "state" in m]
            assert len(results) == 1, job_id  # one worker wrote it
        for service in (first, second):
            log = service.output()
            errors = [line for line in log.splitlines() if line.startswith("ERROR") or "Traceback" in line]
            assert not errors and "IllegalTransition" not in log, log[-3000:]
    finally:
        for service in (first, second):
            if service is not None:
                service.stop()
        kill_leftover_workers(make_settings(data_dir, database_url=database_url))


def test_claims_are_compare_and_set_even_without_the_lock(tmp_path: Path) -> None:
    """Two supervisors that both think they lead (no lock): still no job is started twice."""
    from server.jobs.lock import StoreLock

    class NoLock:  # what a broken lock would be: everybody holds it
        def try_acquire(self) -> bool:
            return True

        def still_held(self) -> bool:
            return True

        def holder(self) -> str:
            return "nobody"

        def release(self) -> None:
            return None

    nolock: StoreLock = NoLock()
    settings = make_settings(tmp_path / "data", max_concurrent_jobs=4)
    try:
        with running_service(settings) as one, running_service(settings) as two:
            for api in (one, two):
                supervisor = api.client.app.state.supervisor  # type: ignore[attr-defined]
                supervisor.store_lock = nolock
                supervisor._try_to_lead()
            assert [api.client.get("/api/health").json()["supervisor"] for api in (one, two)] == ["active"] * 2
            ids = [one.submit("scrape", ONE_PASS)["id"] for _ in range(12)]
            for job_id in ids:
                one.wait(job_id, "succeeded", timeout=300, until=lambda j: j["exit_code"] is not None)
            for job_id in ids:
                kinds = Counter(_kinds(one.events(job_id)))
                assert kinds["worker_started"] == 1 and kinds["worker_exited"] == 1, kinds
                assert _ends(one.events(job_id)) == ["succeeded"]
    finally:
        kill_leftover_workers(settings)


# -- 7. one winner among operators --------------------------------------------------------------------


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[str, Api]]:
    from server.telemetry import free_port

    settings = make_settings(tmp_path / "data", port=free_port())
    with serving(settings) as url, httpx.Client(base_url=url, timeout=30) as client:
        yield url, Api(client, settings)  # type: ignore[arg-type]


def _at_once(url: str, job_id: str, actions: list[str]) -> list[httpx.Response]:
    barrier = threading.Barrier(len(actions))

    def act(action: str) -> httpx.Response:
        with httpx.Client(base_url=url, timeout=30) as client:
            barrier.wait()
            return client.post(f"/api/jobs/{job_id}/{action}", headers=auth("operator"))

    with ThreadPoolExecutor(len(actions)) as pool:
        return list(pool.map(act, actions))


def test_of_five_simultaneous_resets_exactly_one_is_accepted(served: tuple[str, Api]) -> None:
    url, api = served
    job = api.submit("scrape", STUCK_SCRAPE)
    api.wait(job["id"], "needs_attention")
    responses = _at_once(url, job["id"], ["reset"] * 5)
    codes = sorted(r.status_code for r in responses)
    assert codes == [200, 409, 409, 409, 409], [r.text for r in responses]
    accepted = next(r for r in responses if r.status_code == 200).json()
    assert accepted["reset_requested_by"] == "olive"  # the dashboard holds its buttons meanwhile
    for refused in (r for r in responses if r.status_code == 409):
        assert "being reset" in refused.json()["detail"] or "is running" in refused.json()["detail"]
    done = api.wait(job["id"], "succeeded")
    assert done["result"]["passes_done"] == 2
    kinds = Counter(_kinds(api.events(job["id"])))
    assert kinds["reset_requested"] == 1 and kinds["reset"] == 1 and kinds["command_ignored"] == 0


def test_a_reset_and_an_abort_at_once_have_one_winner(served: tuple[str, Api]) -> None:
    url, api = served
    job = api.submit("scrape", STUCK_SCRAPE)
    api.wait(job["id"], "needs_attention")
    pid = worker_pid(job, api.settings)
    os.kill(pid, signal.SIGSTOP)  # the run cannot answer either one before both were asked
    try:
        reset, abort = _at_once(url, job["id"], ["reset", "abort"])
    finally:
        os.kill(pid, signal.SIGCONT)
    assert sorted([reset.status_code, abort.status_code]) == [200, 409], (reset.text, abort.text)
    winner = "succeeded" if reset.status_code == 200 else "aborted"
    done = api.wait(job["id"], winner)
    kinds = Counter(_kinds(api.events(job["id"])))
    assert kinds["reset_requested"] + kinds["abort_requested"] == 1
    assert done["state"] == winner


def test_a_second_abort_is_409_and_says_who_asked_first(service: Api) -> None:
    job = service.submit("scrape", STUCK_SCRAPE)
    service.wait(job["id"], "needs_attention")
    pid = worker_pid(job, service.settings)
    os.kill(pid, signal.SIGSTOP)  # a run that takes its time to stop
    try:
        assert service.post(job["id"], "abort").status_code == 200
        again = service.post(job["id"], "abort", role="admin")
        assert again.status_code == 409 and "already being aborted (asked by olive" in again.json()["detail"]
    finally:
        os.kill(pid, signal.SIGCONT)
    service.wait(job["id"], "aborted")
    assert wait_group_gone(pid)


def test_abort_of_a_job_whose_worker_is_gone_ends_it_at_once(service: Api) -> None:
    job = service.submit("scrape", STUCK_SCRAPE)
    service.wait(job["id"], "needs_attention")
    supervisor = service.client.app.state.supervisor  # type: ignore[attr-defined]
    with ThreadPoolExecutor(1) as pool:
        supervisor._lock.acquire()  # the worker dies between two of the supervisor's rounds
        try:
            os.kill(worker_pid(job, service.settings), signal.SIGKILL)
            wait_for(lambda: not worker_alive(job, service.settings), what="the worker to die")
            pending = pool.submit(service.post, job["id"], "abort")
            time.sleep(0.5)
        finally:
            supervisor._lock.release()
        response = pending.result()
    assert response.status_code == 200, response.text
    assert response.json()["state"] == "aborted"  # in the answer itself, not at some later round
    assert "aborted by olive (killed by SIGKILL)" in response.json()["exit_reason"]


# -- 11. a job's end as soon as it is known ------------------------------------------------------------


def test_a_job_ends_when_its_result_is_known_not_when_its_viewers_have_closed(tmp_path: Path) -> None:
    from server.telemetry import free_port

    settings = make_settings(tmp_path / "data", viser_view=True, port=free_port())
    try:
        with running_service(settings) as api:
            job = api.wait(api.submit("scrape", ONE_PASS)["id"], "succeeded", until=lambda j: j["exit_code"] == 0)
            events = api.events(job["id"])
            kinds = _kinds(events)
            ended = next(i for i, e in enumerate(events) if e["kind"] == "state" and e["data"]["to"] == "succeeded")
            assert kinds.index("worker_exited") > ended  # recorded as succeeded while the worker still closed
            assert job["exit_reason"] and job["result"]["passes_done"] == 1
    finally:
        kill_leftover_workers(settings)


def test_a_killed_workers_recording_verifies_once_its_job_has_ended(service: Api) -> None:
    from server.rerun_command import RERUN, rerun_environ

    job = service.submit("scrape", {"policy": "scripted", "regions": 24, "passes": 5})
    service.wait(job["id"], "running", until=lambda j: j["progress"].get("region", 0) >= 1)
    os.killpg(worker_pid(job, service.settings), signal.SIGKILL)
    service.wait(job["id"], "failed")
    note = wait_for(
        lambda: next((e for e in service.events(job["id"]) if e["kind"] == "recording"), None),
        timeout=180,  # a repair or a rebuild in a process of its own, on a busy machine
        what="the recording's check",
    )
    # Cut short and repaired; or, killed before its recorder (started in the background) wrote
    # anything, rebuilt from the job's messages.
    assert "repaired" in note["message"] or "rebuilt from the job's messages" in note["message"], note
    recording = service.settings.jobs_dir.resolve() / job["id"] / "recording.rrd"
    verified = subprocess.run(
        [str(RERUN), "rrd", "verify", str(recording)], env=rerun_environ(), capture_output=True, text=True
    )
    assert verified.returncode == 0, verified.stderr[-2000:]


def test_a_standby_that_takes_over_starts_the_live_viewer_the_old_one_held(tmp_path: Path) -> None:
    from server.telemetry import free_port

    data_dir, database_url = tmp_path / "data", test_database_url()
    viewer = {"rerun_viewer": "true", "rerun_grpc_port": free_port(), "rerun_web_port": free_port()}
    first = ServiceProcess(data_dir, tmp_path / "first.log", database_url, **viewer).start()
    second = None
    try:
        assert first.health()["rerun_viewer"] == "up"
        second = ServiceProcess(data_dir, tmp_path / "second.log", database_url, **viewer).start()
        standby = second.health()
        assert standby["supervisor"] == "standby" and standby["rerun_viewer"] == "down"
        assert standby["status"] == "ok", standby  # by design: the active service's viewer serves live runs
        first.kill()
        health = wait_for(
            lambda: (h := second.health())["supervisor"] == "active" and h["rerun_viewer"] == "up" and h,
            timeout=60,
            what="the standby to lead, with its own viewer",
        )
        assert health["status"] == "ok", health
        response = httpx.post(
            f"{second.url}/api/jobs", json={"kind": "scrape", "params": STUCK_SCRAPE}, headers=auth("operator")
        )
        job_id = response.json()["id"]
        live = wait_for(
            lambda: (j := httpx.get(f"{second.url}/api/jobs/{job_id}").json())["state"] == "needs_attention" and j,
            timeout=90,
        )
        assert live["viewers"]["rerun"] and "proxy" in live["viewers"]["rerun"]
        httpx.post(f"{second.url}/api/jobs/{job_id}/abort", headers=auth("operator"))
    finally:
        for service in (first, second):
            if service is not None:
                service.stop()
        kill_leftover_workers(make_settings(data_dir, database_url=database_url))
