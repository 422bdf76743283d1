"""The supervisor with real worker processes: stuck scraper and reset, abort, dead workers, restarts."""

from __future__ import annotations

import contextlib
import os
import signal
import time
from pathlib import Path

import pytest

from server.settings import Settings
from tests.server.conftest import (
    ESCALATION,
    EXECUTORS,
    STUCK_SCRAPE,
    Api,
    executor_settings,
    kill_leftover_workers,
    local_only,
    make_settings,
    running_service,
    wait_for,
    wait_group_gone,
    worker_pid,
)

TRAIN_LONG = {"algo": "sac", "preset": "cpu", "steps": 50_000, "eval": {"every": 10_000, "episodes": 2}}


pytestmark = pytest.mark.process

# The behaviours whose path differs on a Ray cluster (commands, signals and re-attaching through its
# driver, seeds spread over nodes): these run on both executors, the rest on local processes only.
ON_RAY_TOO = {
    "test_a_stuck_scraper_needs_attention_and_reset_resumes_the_run_to_success",
    "test_abort_during_scraping_stops_the_run_safely_and_leaves_no_process",
    "test_abort_of_an_experiment_stops_every_seed",
    "test_a_worker_that_ignores_abort_is_terminated_then_killed",
    "test_a_killed_worker_is_marked_failed_within_seconds",
    "test_a_restarted_service_reattaches_to_a_running_job",
    "test_a_job_claimed_but_never_started_is_queued_again_and_runs_once",
}


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "executor" in metafunc.fixturenames:
        executors = EXECUTORS if metafunc.function.__name__ in ON_RAY_TOO else ["local"]
        metafunc.parametrize("executor", executors)


@pytest.fixture
def settings(executor: str, request: pytest.FixtureRequest, tmp_path: Path) -> Settings:
    """Real worker processes: local ones, and for ``ON_RAY_TOO`` a Ray cluster's on loopback."""
    return make_settings(tmp_path / "data", **executor_settings(executor, request))


def _kinds(api: Api, job_id: str) -> list[str]:
    return [e["kind"] for e in api.events(job_id)]


def test_a_stuck_scraper_needs_attention_and_reset_resumes_the_run_to_success(service: Api) -> None:
    job = service.submit("scrape", STUCK_SCRAPE)
    waiting = service.wait(job["id"], "needs_attention")
    assert waiting["progress"]["run_state"] == "needs_attention"
    assert (
        "stuck" in waiting["progress"]["run_reason"] and "Free the scraper by hand" in waiting["progress"]["run_reason"]
    )
    stuck = [e for e in service.events(job["id"]) if e["kind"] == "stuck"]
    assert stuck and "Free the scraper by hand" in stuck[0]["message"]

    assert service.post(job["id"], "reset", role="viewer").status_code == 403  # viewers cannot
    response = service.post(job["id"], "reset")
    assert response.status_code == 200, response.text

    done = service.wait(job["id"], "succeeded")
    assert done["result"]["passes_done"] == 2  # the interrupted pass was redone, then region 2
    events = service.events(job["id"])
    transitions = [e["data"]["to"] for e in events if e["kind"] == "state"]
    assert transitions == ["running", "needs_attention", "running", "succeeded"]
    requested = next(e for e in events if e["kind"] == "reset_requested")
    assert requested["by"] == "olive"
    performed = next(e for e in events if e["kind"] == "reset")
    assert performed["by"] == "olive" and performed["id"] > requested["id"]


def test_abort_during_scraping_stops_the_run_safely_and_leaves_no_process(service: Api) -> None:
    job = service.submit("scrape", {"policy": "scripted", "regions": 24, "passes": 5})
    service.wait(job["id"], "running", until=lambda j: "region" in j["progress"])
    pgid = worker_pid(job, service.settings)
    response = service.post(job["id"], "abort")
    assert response.status_code == 200 and response.json()["abort_requested_by"] == "olive"
    done = service.wait(job["id"], "aborted")
    assert done["exit_reason"] == "aborted by olive"
    assert done["result"]["passes_done"] < 120
    assert wait_group_gone(pgid)
    kinds = _kinds(service, job["id"])
    assert kinds.index("abort_requested") < kinds.index("abort")  # the run itself retreated and stopped
    assert "signal" not in kinds  # cooperative: no signal was needed


def test_abort_of_an_evaluation_names_the_operator_not_the_signal(service: Api) -> None:
    """An evaluation stops on SIGTERM alone (the escalation's, at once): its end names who aborted it."""
    job = service.submit("evaluate", {"episodes": 1_000})
    # Its recording is begun once the run has set its SIGTERM handler (before, a SIGTERM kills it).
    recording = service.settings.jobs_dir.resolve() / job["id"] / "recording.rrd"
    wait_for(recording.exists, 120, "the evaluation's recording")
    assert service.post(job["id"], "abort").status_code == 200
    done = service.wait(job["id"], "aborted", timeout=60)
    assert done["exit_reason"] == "aborted by olive (its worker was sent SIGTERM)", done["exit_reason"]


def test_abort_during_training_saves_and_stops_with_no_process_left(service: Api) -> None:
    job = service.submit("train", TRAIN_LONG)
    service.wait(job["id"], "running", until=lambda j: j["progress"].get("steps", 0) > 100, timeout=120)
    pgid = worker_pid(job, service.settings)
    assert service.post(job["id"], "abort").status_code == 200
    done = service.wait(job["id"], "aborted", timeout=60)
    assert done["exit_reason"] == "aborted by olive (stopped: stop requested)", done["exit_reason"]
    assert done["result"]["end"] == "stopped" and 100 < done["result"]["steps"] < 50_000
    assert wait_group_gone(pgid)
    assert "signal" not in _kinds(service, job["id"])  # the abort command stopped it: no signal was needed
    files = {f["path"] for f in service.client.get(f"/api/jobs/{job['id']}/files").json()}
    assert {"model_latest.zip", "config.yaml", "result.json", "progress.json"} <= files


def test_abort_of_an_experiment_stops_every_seed(settings: Settings) -> None:
    with running_service(settings) as service:
        job = service.submit("train", {**TRAIN_LONG, "seeds": [0, 1], "workers": 2})
        service.wait(
            job["id"],
            "running",
            until=lambda j: len(j["progress"].get("seeds", {})) == 2 and j["progress"]["steps"] > 100,
            timeout=120,
        )
        pgid = worker_pid(job, service.settings)
        assert service.post(job["id"], "abort").status_code == 200
        done = service.wait(job["id"], "aborted", timeout=90)
    assert done["exit_reason"] == "aborted by olive (stopped on request)", done["exit_reason"]
    assert done["result"] is not None, done["exit_reason"]
    assert set(done["result"]["exit_codes"]) == {"0", "1"}
    assert wait_group_gone(pgid)
    # The seeds' own processes too (on Ray they ran in the nodes' actors, outside the worker's group).
    deadline = time.monotonic() + 10
    while (_seed_process(job["id"], 0) or _seed_process(job["id"], 1)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _seed_process(job["id"], 0) is None and _seed_process(job["id"], 1) is None, "a seed outlived the abort"


def _seed_process(job_id: str, seed: int) -> int | None:
    """The pid of job ``job_id``'s seed ``seed``: its `scrapelab train` process, wherever its
    executor started it on this machine (``<job>/seed_<n>`` locally, ``<job>-seed_<n>`` in a node's
    directory on the loopback Ray cluster)."""
    for entry in Path("/proc").iterdir():
        try:
            cmdline = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        is_train = "scrapelab.cli" in cmdline and "train" in cmdline and "--out" in cmdline[:-1]
        out = Path(cmdline[cmdline.index("--out") + 1]) if is_train else None
        if out is not None and out.name.endswith(f"seed_{seed}") and job_id in str(out):
            return int(entry.name)
    return None


def test_a_seed_that_dies_fails_with_its_reason_while_the_others_finish(service: Api) -> None:
    params = {**TRAIN_LONG, "steps": 700, "eval": {"every": 350, "episodes": 1}, "seeds": [0, 1], "workers": 2}
    job = service.submit("train", params)
    service.wait(
        job["id"],
        "running",
        until=lambda j: len(j["progress"].get("seeds", {})) == 2 and j["progress"]["steps"] > 100,
        timeout=120,
    )
    pid = _seed_process(job["id"], 1)
    assert pid is not None, "seed 1's process"
    os.kill(pid, signal.SIGKILL)
    done = service.wait(job["id"], "failed", timeout=300)
    assert done["exit_reason"].startswith("seeds failed: seed 1 ("), done["exit_reason"]
    assert "seed 0" not in done["exit_reason"]
    assert done["result"]["exit_codes"] == {"0": 0, "1": -signal.SIGKILL}  # the other seed trained to its end
    finished = {row["seed"]: row for row in done["result"]["table"]}
    assert finished["seed_0"]["steps"] == 700


def test_a_worker_that_ignores_abort_is_terminated_then_killed(settings: Settings) -> None:
    settings = settings.model_copy(update=ESCALATION)  # a stopped worker: the machine's load is no matter
    try:
        with running_service(settings) as service:
            job = service.submit("scrape", STUCK_SCRAPE)
            service.wait(job["id"], "needs_attention")
            pgid = worker_pid(job, service.settings)
            os.kill(pgid, signal.SIGSTOP)  # a hung worker: reads no command, handles no SIGTERM
            try:
                assert service.post(job["id"], "abort").status_code == 200
                done = service.wait(job["id"], "aborted", timeout=60)
            finally:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pgid, signal.SIGCONT)
            assert "SIGKILL" in done["exit_reason"]
            signals = [e["message"] for e in service.events(job["id"]) if e["kind"] == "signal"]
            assert [s.split()[0] for s in signals] == ["SIGTERM", "SIGKILL"]
            assert wait_group_gone(pgid)
    finally:
        kill_leftover_workers(settings)


def test_a_killed_worker_is_marked_failed_within_seconds(service: Api) -> None:
    job = service.submit("scrape", STUCK_SCRAPE)
    service.wait(job["id"], "needs_attention")
    os.kill(worker_pid(job, service.settings), signal.SIGKILL)
    done = service.wait(job["id"], "failed", timeout=20)  # seen by its own supervisor, not a later one
    assert "killed by SIGKILL" in done["exit_reason"]
    assert [e["data"]["to"] for e in service.events(job["id"]) if e["kind"] == "state"][-1] == "failed"


def test_a_restarted_service_reattaches_to_a_running_job(settings: Settings) -> None:
    with running_service(settings) as api:
        job = api.submit("scrape", STUCK_SCRAPE)
        api.wait(job["id"], "needs_attention")
        pid = worker_pid(job, settings)
    os.kill(pid, 0)  # the service stopped; the run did not
    with running_service(settings) as api:
        assert api.job(job["id"])["state"] == "needs_attention"
        assert "reattached" in _kinds(api, job["id"])
        assert api.post(job["id"], "reset").status_code == 200
        done = api.wait(job["id"], "succeeded")
        assert done["result"]["passes_done"] == 2
        kinds = _kinds(api, job["id"])
        assert kinds.count("stuck") == 1 and kinds.count("submitted") == 1  # nothing recorded twice


def test_a_job_that_died_while_the_service_was_down_is_marked_failed(settings: Settings) -> None:
    local_only(settings, "the worker is this test's child, and its death is seen by nobody but the next service")
    with running_service(settings) as api:
        job = api.submit("scrape", STUCK_SCRAPE)
        api.wait(job["id"], "needs_attention")
        pid = worker_pid(job, settings)
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)  # it was this test process's child
    with running_service(settings) as api:
        done = api.job(job["id"])
        assert done["state"] == "failed"
        assert "while the service was down" in done["exit_reason"]


def test_a_job_that_finished_while_the_service_was_down_keeps_its_result(settings: Settings) -> None:
    from server.jobs import channel
    from workflows.messages import Command, CommandName

    local_only(settings, "the reset is written into the job's directory by hand")
    with running_service(settings) as api:
        job = api.submit("scrape", STUCK_SCRAPE)
        api.wait(job["id"], "needs_attention")
        pid = worker_pid(job, settings)
    channel.send_command(settings.jobs_dir.resolve() / job["id"], Command(cmd=CommandName.reset, by="olive"))  # by hand
    os.waitpid(pid, 0)
    with running_service(settings) as api:
        done = api.job(job["id"])
        assert done["state"] == "succeeded" and done["result"]["passes_done"] == 2
        assert "reset" in _kinds(api, job["id"])  # its messages were read after the restart


def test_a_message_the_service_cannot_read_is_recorded_and_the_run_goes_on(service: Api) -> None:
    """A worker of a newer scrapelab (or a damaged line) says something this service cannot read:
    the job's events say so, once, and the job carries on to its end."""
    from workflows.files import append_jsonl
    from workflows.messages import SCHEMA_VERSION

    local_only(service.settings, "the message is written into the job's directory by hand")
    job = service.submit("scrape", STUCK_SCRAPE)
    service.wait(job["id"], "needs_attention")
    messages = service.settings.jobs_dir.resolve() / job["id"] / "messages.jsonl"
    newer = {"v": SCHEMA_VERSION + 1, "type": "telemetry", "t": time.time(), "torque": [0.0] * 7}
    for _ in range(3):
        append_jsonl(messages, newer)
    assert service.post(job["id"], "reset").status_code == 200
    service.wait(job["id"], "succeeded")
    unreadable = [e for e in service.events(job["id"]) if e["kind"] == "unreadable_message"]
    assert len(unreadable) == 1, unreadable
    assert (
        f"schema version {SCHEMA_VERSION + 1}, newer than this scrapelab's {SCHEMA_VERSION}" in unreadable[0]["message"]
    )


def test_a_worker_its_launcher_never_recorded_does_not_run(tmp_path: Path) -> None:
    """The service died between starting a worker and writing its id: nobody could follow or stop
    that worker, so it must end without touching the robot, and say why."""
    import subprocess
    import sys

    from server.jobs import channel

    run_dir = tmp_path / "job"
    channel.write_job_file(run_dir, "orphan", "scrape", {"policy": "scripted", "regions": 1, "passes": 1})
    env = {**os.environ, "SCRAPELAB_LAUNCH_CONFIRM_S": "0.5"}
    done = subprocess.run(
        [sys.executable, "-m", "server.worker", str(run_dir)], env=env, capture_output=True, timeout=60
    )
    assert done.returncode == 3, done.stderr.decode()[-2000:]
    assert "never recorded worker" in done.stderr.decode()
    # It wrote nothing the job's next worker (the next supervisor queues the job again) would find.
    assert channel.read_exit(run_dir) is None
    messages, _ = channel.read_messages(run_dir, 0)
    assert messages == []  # it never started the run
    assert channel.heartbeat_age(run_dir) is None


def test_a_stand_by_records_the_worker_its_dead_launcher_did_not(settings: Settings) -> None:
    """A worker whose start the dead service never recorded is found by its id in the job's
    directory: the next supervisor records that it started, then follows it to its end."""
    from sqlalchemy import create_engine, text

    with running_service(settings) as api:
        job = api.submit("scrape", STUCK_SCRAPE)
        api.wait(job["id"], "needs_attention")
        pid = worker_pid(job, settings)
    engine = create_engine(settings.sqlalchemy_url)
    with engine.begin() as connection:  # as if the launcher had died before this was committed
        connection.execute(text("update jobs set worker_id = null where id = :id"), {"id": job["id"]})
        connection.execute(
            text("delete from job_events where job_id = :id and kind = 'worker_started'"), {"id": job["id"]}
        )
    engine.dispose()
    with running_service(settings) as api:
        events = api.events(job["id"])
        started = [e for e in events if e["kind"] == "worker_started"]
        assert len(started) == 1 and str(pid) in started[0]["message"] and "taking over" in started[0]["message"]
        assert "reattached" in _kinds(api, job["id"])
        assert api.post(job["id"], "reset").status_code == 200
        assert api.wait(job["id"], "succeeded")["result"]["passes_done"] == 2


def test_a_job_claimed_but_never_started_is_queued_again_and_runs_once(settings: Settings) -> None:
    """The service died between claiming a job (``running``) and starting its worker: the next
    supervisor finds no worker for it, on any executor, and queues it again rather than failing it."""
    from sqlalchemy import create_engine, text

    settings = settings.model_copy(update={"max_concurrent_jobs": 1})
    with running_service(settings) as api:
        holder = api.submit("scrape", STUCK_SCRAPE)  # keeps the one slot while the service is down
        api.wait(holder["id"], "needs_attention")
        claimed = api.submit("scrape", {"policy": "scripted", "regions": 1, "passes": 1})
        assert api.job(claimed["id"])["state"] == "queued"
    engine = create_engine(settings.sqlalchemy_url)
    with engine.begin() as connection:  # as if the launcher had died just after its claim's commit
        connection.execute(
            text("update jobs set state = 'running', started_at = created_at where id = :id"), {"id": claimed["id"]}
        )
    engine.dispose()
    with running_service(settings) as api:
        api.wait(claimed["id"], "queued")
        queued_again = [e for e in api.events(claimed["id"]) if e["kind"] == "state" and e["data"]["to"] == "queued"]
        assert len(queued_again) == 1 and "stopped before starting its worker" in queued_again[0]["message"]
        assert api.post(holder["id"], "reset").status_code == 200
        assert api.wait(holder["id"], "succeeded")
        done = api.wait(claimed["id"], "succeeded")
        assert done["result"]["passes_done"] == 1
        started = [e for e in api.events(claimed["id"]) if e["kind"] == "worker_started"]
        assert len(started) == 1, started
