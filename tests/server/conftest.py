"""A real service (the FastAPI app with its supervisor) over a temporary data directory, real
worker processes, and helpers to submit jobs and wait for their states."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import pytest
import uvicorn
from fastapi.testclient import TestClient

from server.app import create_app
from server.jobs.executor import Executor
from server.settings import Settings
from tests.support import tiers

TOKENS = {"admin": "ada-secret-0001", "operator": "olive-secret-001", "viewer": "vera-secret-0001"}
TOKEN_SETTING = "admin:ada-secret-0001:ada,operator:olive-secret-001:olive,viewer:vera-secret-0001:vera"
SMALL_SCRAPE: dict[str, Any] = {"policy": "scripted", "regions": 2, "passes": 1}
STUCK_SCRAPE: dict[str, Any] = {**SMALL_SCRAPE, "faults": [{"region": 0, "pass": 0}]}


def test_database_url() -> str | None:
    """With ``SCRAPELAB_TEST_POSTGRES`` (a server URL, e.g. ``postgresql+psycopg://postgres@/postgres?host=/tmp``),
    a fresh PostgreSQL database for each service; otherwise None: SQLite in the data directory."""
    base = os.environ.get("SCRAPELAB_TEST_POSTGRES")
    if not base:
        return None
    import uuid

    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    name = f"scrapelab_test_{uuid.uuid4().hex[:10]}"
    admin = create_engine(base, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f'CREATE DATABASE "{name}"'))
    admin.dispose()
    return make_url(base).set(database=name).render_as_string(hide_password=False)


def make_settings(data_dir: Path, **overrides: Any) -> Settings:
    values: dict[str, Any] = {
        "data_dir": data_dir,
        "database_url": test_database_url(),
        "api_tokens": TOKEN_SETTING,
        "poll_interval_s": 0.05,
        # Jobs in threads of the test's process (server/jobs/inline_executor.py): the supervisor's
        # logic without a Python start per job; worker processes for a test marked ``process`` or
        # ``browser`` (tests/support/tiers.py).
        "executor": tiers.default_executor,
        # A service's graces, long enough for a loaded machine: an abort a run takes cooperatively
        # must not be escalated because the machine is busy (a test of the escalation itself sets
        # short ones: ESCALATION).
        "abort_grace_s": 30.0,
        "kill_grace_s": 10.0,
        # The live viewers have tests of their own (test_telemetry.py); recordings are always written.
        "rerun_viewer": False,
        "viser_view": False,
        **overrides,
    }
    return Settings(**values)


# Graces for a test of the escalation itself (a worker that cannot take the abort: stopped, hung).
ESCALATION = {"abort_grace_s": 3.0, "kill_grace_s": 3.0}


def auth(role: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {TOKENS[role]}"}


class Api:
    def __init__(self, client: TestClient, settings: Settings) -> None:
        self.client = client
        self.settings = settings

    def submit(self, kind: str, params: dict[str, Any], role: str = "operator") -> dict[str, Any]:
        response = self.client.post("/api/jobs", json={"kind": kind, "params": params}, headers=auth(role))
        assert response.status_code == 201, response.text
        return response.json()

    def job(self, job_id: str) -> dict[str, Any]:
        response = self.client.get(f"/api/jobs/{job_id}")
        assert response.status_code == 200, response.text
        return response.json()

    def events(self, job_id: str) -> list[dict[str, Any]]:
        return self.client.get(f"/api/jobs/{job_id}/events").json()

    def post(self, job_id: str, action: str, role: str = "operator") -> Any:
        return self.client.post(f"/api/jobs/{job_id}/{action}", headers=auth(role))

    def supervised(self, rounds: int = 3, timeout: float = 60.0) -> None:
        """Wait until the service's supervisor has made ``rounds`` more rounds over the jobs: what
        "it has had every chance to act" means, however slow the machine (not a fixed sleep)."""
        app = getattr(self.client, "app", None) or SERVED[str(self.client.base_url).rstrip("/")]
        supervisor = app.state.supervisor
        target = supervisor.rounds + rounds
        wait_for(lambda: supervisor.rounds >= target, timeout, f"{rounds} rounds of the supervisor")

    def wait(self, job_id: str, *states: str, timeout: float = 90.0, until: Any = None) -> dict[str, Any]:
        """Poll until the job is in one of ``states`` (and ``until(job)`` holds, if given)."""
        deadline = time.monotonic() + timeout
        job = self.job(job_id)
        while time.monotonic() < deadline:
            job = self.job(job_id)
            if job["state"] in states and (until is None or until(job)):
                return job
            if job["state"] in ("succeeded", "failed", "aborted") and job["state"] not in states:
                break
            time.sleep(0.1)
        raise AssertionError(f"job {job_id} is {job['state']} ({job['exit_reason']}), expected {states}")


@contextmanager
def running_service(settings: Settings) -> Iterator[Api]:
    with TestClient(create_app(settings)) as client:
        yield Api(client, settings)


def worker_pid(job: dict[str, Any], settings: Settings) -> int:
    from sqlalchemy import create_engine, text

    engine = create_engine(settings.sqlalchemy_url)
    with engine.connect() as connection:
        worker = connection.execute(text("select worker_id from jobs where id = :id"), {"id": job["id"]}).scalar()
    engine.dispose()
    assert worker, f"job {job['id']} has no worker"
    return int(worker.split(":")[0])


def group_alive(pgid: int) -> bool:
    """Whether any process of the group still runs (zombies waiting for our wait() do not count)."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            return True
    return False


def wait_group_gone(pgid: int, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not group_alive(pgid):
            return True
        time.sleep(0.1)
    return False


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return make_settings(tmp_path / "data")


@pytest.fixture
def service(settings: Settings) -> Iterator[Api]:
    with running_service(settings) as api:
        yield api
    kill_leftover_workers(settings)


def kill_leftover_workers(settings: Settings) -> None:
    """Whatever a failed test left running must not outlive it."""
    from sqlalchemy import create_engine, text

    engine = create_engine(settings.sqlalchemy_url)
    with engine.connect() as connection:
        workers = connection.execute(text("select worker_id from jobs where worker_id is not null")).scalars().all()
    engine.dispose()
    for worker in workers:
        pid = worker.split(":")[0]
        if pid.isdigit():  # an inline worker (a thread) has no process: its service's end ends it
            with suppress(ProcessLookupError, PermissionError):
                os.killpg(int(pid), signal.SIGKILL)


# The apps serving() runs, by their URL: a test's Api on one can still ask its supervisor.
SERVED: dict[str, Any] = {}


@contextmanager
def serving(service_settings: Settings, executor: Executor | None = None) -> Iterator[str]:
    """The service on a real uvicorn server on loopback, in a thread of this process; on the way
    out it stops, then ends whatever its jobs left running (a failed test's workers too)."""
    # On the settings' port: the links the service gives (viewers, recordings) name it.
    app = create_app(service_settings, executor)
    config = uvicorn.Config(app, host="127.0.0.1", port=service_settings.port, log_level="warning")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = ""
    try:
        deadline = time.monotonic() + 30
        while not server.started:
            assert time.monotonic() < deadline, "the service did not start"
            time.sleep(0.05)
        port = server.servers[0].sockets[0].getsockname()[1]
        url = f"http://127.0.0.1:{port}"
        SERVED[url] = app
        yield url
    finally:
        SERVED.pop(url, None)
        server.should_exit = True
        thread.join(timeout=30)
        kill_leftover_workers(service_settings)


def wait_for(check: Any, timeout: float = 60.0, what: str = "") -> Any:
    """Poll ``check`` until it returns something true (returned), or fail saying ``what`` was awaited."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what or check}")


# -- executors: the supervision tests run on each ----------------------------------------------
EXECUTORS = ["local", "ray"]
RAY_ROBOT = "panda-ray"  # held by the loopback cluster's second node


@pytest.fixture(scope="package")
def ray_cluster() -> Iterator[Any]:
    """A real Ray cluster on loopback, started once (only this package's tests use it): a
    head, and a second node (its own temporary directory) holding robot ``panda-ray``; stopped, with
    its directories, after them, so that its daemons do not share the cores with the rest."""
    pytest.importorskip("ray", reason="the Ray executor's tests need Ray: pip install -e '.[ray]'")
    from server.jobs.ray_loopback import LoopbackCluster

    cluster = LoopbackCluster()
    cluster.start({"robot-node": [RAY_ROBOT]})
    try:
        yield cluster
    finally:
        cluster.stop()


def executor_settings(executor: str, request: pytest.FixtureRequest) -> dict[str, Any]:
    """The settings that put a service's workers on ``executor`` (starting the Ray cluster if needed)."""
    if executor == "ray":
        cluster = request.getfixturevalue("ray_cluster")
        return {"executor": "ray", "ray_address": cluster.address, "ray_auth_token": cluster.token}
    return {"executor": executor}


def local_only(settings: Settings, why: str) -> None:
    """For a test of the local executor's own files (the job's directory is the worker's)."""
    if settings.executor != "local":
        pytest.skip(f"local executor only: {why}")
