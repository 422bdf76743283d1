"""Robots in the service (issue 15): the built-in simulation and configured Franka robots, their
states, a job that names one, and one job per robot at a time, across restarts and racing writers.

The Franka robots here are loopback addresses: one where nothing listens (unreachable), one where
the test listens on a plain TCP port (reachable, but it never speaks libfranka). Workers wait at a
gate (a file ``go`` in the job's directory), so a job holds its robot for as long as a test needs.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import yaml
from pydantic import ValidationError
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm.exc import StaleDataError

from server.app import create_app
from server.db import make_engine, make_session_factory, migrate
from server.jobs import leases
from server.jobs.executor import LocalProcessExecutor
from server.jobs.store import create_job
from server.models import Job, RobotLease
from server.settings import Settings
from server.telemetry import free_port
from tests.server.conftest import Api, auth, kill_leftover_workers, make_settings, wait_for, wait_group_gone, worker_pid

# sh -c GATE <python> <job directory>: wait for the test to open the gate, then be the worker.
GATE = 'while [ ! -e "$1/go" ]; do sleep 0.05; done; exec "$0" -m server.worker "$1"'
ONE_PASS: dict[str, Any] = {"policy": "scripted", "regions": 1, "passes": 1}
# A driver that finds no libfranka behind the port gives up in seconds, not the default 30.
FRANKA_CONFIG: dict[str, Any] = {"realtime": "ignore", "connect_timeout_s": 2.0, "step_timeout_s": 2.0}


@pytest.fixture
def listening() -> Iterator[socket.socket]:
    """A plain TCP listener on a free loopback port: a robot that answers, but not as libfranka."""
    with socket.create_server(("127.0.0.1", 0)) as server:
        server.setblocking(False)
        yield server


@pytest.fixture
def listener(listening: socket.socket) -> int:
    return int(listening.getsockname()[1])


def probes_received(server: socket.socket) -> int:
    """How many connections (the service's probes) reached ``server`` since this was last asked."""
    count = 0
    while True:
        try:
            connection, _ = server.accept()
        except BlockingIOError:
            return count
        connection.close()
        count += 1


def robots_file(path: Path, reachable_port: int, reachable: str = "127.0.0.1") -> Path:
    path.write_text(
        yaml.safe_dump(
            {
                "robots": [
                    # nothing listens on 127.0.0.3: libfranka's port, the default, is refused
                    {"name": "panda-1", "kind": "franka", "address": "127.0.0.3", "config": FRANKA_CONFIG},
                    {
                        "name": "panda-2",
                        "kind": "franka",
                        "address": reachable,
                        "port": reachable_port,
                        "config": FRANKA_CONFIG,
                    },
                ]
            }
        )
    )
    return path


@pytest.fixture
def robot_settings(tmp_path: Path, listener: int) -> Settings:
    return make_settings(tmp_path / "data", robots=str(robots_file(tmp_path / "robots.yml", listener)))


@contextmanager
def gated_service(settings: Settings) -> Iterator[Api]:
    """The service, its workers each held at a gate until ``open_gate``; workers outlive it."""
    from fastapi.testclient import TestClient

    executor = LocalProcessExecutor(command=("sh", "-c", GATE, sys.executable))
    with TestClient(create_app(settings, executor)) as client:
        yield Api(client, settings)


def open_gate(settings: Settings, job_id: str) -> None:
    (settings.jobs_dir / job_id / "go").touch()


def robots_of(api: Api) -> dict[str, dict[str, Any]]:
    response = api.client.get("/api/robots")
    assert response.status_code == 200, response.text
    return {robot["name"]: robot for robot in response.json()}


def stays_queued(api: Api, job_id: str, seconds: float = 1.5) -> dict[str, Any]:
    """The job is queued now and for ``seconds`` more (many supervisor rounds)."""
    deadline = time.monotonic() + seconds
    job = api.job(job_id)
    while time.monotonic() < deadline:
        job = api.job(job_id)
        assert job["state"] == "queued", job
        time.sleep(0.1)
    return job


# -- settings ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("robots", "says"),
    [
        ('[{"name": "arm", "kind": "ur5", "address": "10.0.0.2"}]', ["robot 'arm'", "kind", "'franka'"]),
        ('[{"name": "sim", "kind": "franka", "address": "10.0.0.2"}]', ["robot 'sim'", "name", "built-in simulation"]),
        ('[{"name": "arm", "kind": "franka", "address": "http://10.0.0.2"}]', ["robot 'arm'", "address"]),
        ('[{"name": "arm", "kind": "franka", "address": "0.0.0.0"}]', ["robot 'arm'", "address", "one machine"]),
        ('[{"name": "arm", "kind": "franka", "address": "10.0.0.2", "port": 0}]', ["robot 'arm'", "port"]),
        ('[{"name": "arm", "kind": "franka", "address": "10.0.0.2", "speed": 3}]', ["robot 'arm'", "speed"]),
        (
            '[{"name": "arm", "kind": "franka", "address": "10.0.0.2", "config": {"force_limit_n": 500}}]',
            ["robot 'arm'", "config.force_limit_n", "200"],
        ),
        (
            '[{"name": "arm", "kind": "franka", "address": "10.0.0.2", "config": {"address": "10.0.0.9"}}]',
            ["robot 'arm'", "config.address", "once"],
        ),
        (
            '[{"name": "a", "kind": "franka", "address": "10.0.0.2"}, {"name": "b", "kind": "franka", '
            '"address": "10.0.0.2"}]',
            ["'a' and 'b'", "one arm, at 10.0.0.2", "give each arm one entry"],
        ),
        (
            '[{"name": "a", "kind": "franka", "address": "10.0.0.2"}, {"name": "a", "kind": "franka", '
            '"address": "10.0.0.3"}]',
            ["['a']", "more than once"],
        ),
        ('{"robots": 3}', ["must be a list"]),
        ("[{", ["not valid JSON"]),
        ("/nowhere/robots.yml", ["cannot read", "/nowhere/robots.yml"]),
    ],
)
def test_unsafe_or_unknown_robots_are_refused_at_start_up(tmp_path: Path, robots: str, says: list[str]) -> None:
    with pytest.raises(ValidationError) as refused:
        Settings(data_dir=tmp_path, robots=robots)
    text = str(refused.value)
    assert "SCRAPELAB_ROBOTS" in text and all(part in text for part in says), text


@pytest.mark.parametrize(
    ("first", "second"),
    [
        ({"address": "127.0.0.1", "port": 1337}, {"address": "127.0.0.1", "port": 1338}),  # the probe's port only
        ({"address": "127.0.0.1"}, {"address": " 127.0.0.1 "}),
        ({"address": "Rig.Lab.example"}, {"address": "rig.lab.example", "port": 2000}),
        ({"address": "::ffff:10.0.0.2"}, {"address": "10.0.0.2"}),
    ],
)
def test_one_arm_under_two_names_is_refused_at_start_up(
    tmp_path: Path, first: dict[str, Any], second: dict[str, Any]
) -> None:
    """The driver connects to libfranka's port 1337 whatever ``port`` says: an address is one arm, and
    two entries for it would let two jobs drive it at once."""
    robots = json.dumps([{"name": "rig", "kind": "franka", **first}, {"name": "rig-alias", "kind": "franka", **second}])
    with pytest.raises(ValidationError) as refused:
        Settings(data_dir=tmp_path, robots=robots)
    text = str(refused.value)
    assert "'rig' and 'rig-alias' are one arm" in text and "give each arm one entry" in text, text
    assert "port is only where GET /api/robots probes it" in text, text


def test_a_service_with_one_arm_under_two_names_does_not_start(tmp_path: Path) -> None:
    robots = tmp_path / "robots.yml"
    robots.write_text(
        yaml.safe_dump(
            [
                {"name": "rig", "kind": "franka", "address": "127.0.0.1", "port": 1337},
                {"name": "rig-alias", "kind": "franka", "address": "127.0.0.1", "port": 1338},
            ]
        )
    )
    result = subprocess.run(
        [str(Path(sys.executable).with_name("scrapelab")), "serve"],
        capture_output=True,
        text=True,
        timeout=60,
        env={"PATH": "/usr/bin:/bin", "SCRAPELAB_DATA_DIR": str(tmp_path / "data"), "SCRAPELAB_ROBOTS": str(robots)},
    )
    assert result.returncode == 2, result.stderr
    assert "'rig' and 'rig-alias' are one arm" in result.stderr and "Traceback" not in result.stderr, result.stderr


def test_robots_at_different_addresses_are_accepted_whatever_their_ports(tmp_path: Path) -> None:
    robots = json.dumps(
        [
            {"name": "panda-1", "kind": "franka", "address": "10.0.0.2"},
            {"name": "panda-2", "kind": "franka", "address": "10.0.0.3"},
        ]
    )
    registry = Settings(data_dir=tmp_path, robots=robots).robot_registry
    assert [robot.name for robot in registry] == ["sim", "panda-1", "panda-2"]


def test_a_robots_config_is_never_quoted_in_an_error(tmp_path: Path) -> None:
    robots = '[{"name": "arm", "kind": "franka", "address": "10.0.0.2", "config": {"realtime": "secret-value-42"}}]'
    with pytest.raises(ValidationError) as refused:
        Settings(data_dir=tmp_path, robots=robots)
    assert "config.realtime" in str(refused.value) and "secret-value-42" not in str(refused.value)


def test_robots_come_from_inline_json_or_a_yaml_file_with_the_drivers_defaults(tmp_path: Path) -> None:
    entry = {"name": "panda-1", "kind": "franka", "address": "10.0.0.2", "config": {"force_limit_n": 15}}
    inline = Settings(data_dir=tmp_path, robots=json.dumps([entry])).robot_registry
    (tmp_path / "robots.yml").write_text(yaml.safe_dump([entry]))
    from_file = Settings(data_dir=tmp_path, robots=str(tmp_path / "robots.yml")).robot_registry
    for registry in (inline, from_file):
        assert [robot.name for robot in registry] == ["sim", "panda-1"]
        panda = registry.resolve("panda-1")
        assert (panda.address, panda.port, panda.exclusive) == ("10.0.0.2", 1337, True)
        assert panda.config["force_limit_n"] == 15 and panda.config["backstop_force_n"] == 25.0  # defaults filled in
        assert panda.config["address"] == "10.0.0.2"
    assert [robot.name for robot in Settings(data_dir=tmp_path).robot_registry] == ["sim"]


# -- GET /api/robots, and a job that names a robot -------------------------------------------------


def test_robots_are_listed_with_their_states(robot_settings: Settings, listener: int, listening: socket.socket) -> None:
    with gated_service(robot_settings) as api:
        robots = robots_of(api)
        assert list(robots) == ["sim", "panda-1", "panda-2"]
        assert robots["sim"] == {
            "name": "sim",
            "kind": "sim",
            "address": None,
            "port": None,
            "state": "idle",
            "job_id": None,
            "queued": 0,
            "reason": None,
            "node": None,  # on the local executor no node holds a robot
            "node_connected": None,
        }
        assert robots["panda-1"]["state"] == "unreachable" and robots["panda-1"]["port"] == 1337
        assert "127.0.0.3:1337" in robots["panda-1"]["reason"]
        assert robots["panda-2"]["state"] == "idle" and robots["panda-2"]["port"] == listener
        assert probes_received(listening) >= 1  # the listing probed the robot
        # Listed again within the probes' lifetime (2 s): answered from their cache, no new probe.
        while True:
            primed = time.monotonic()
            robots_of(api)  # a probe, if the last one's answer has expired
            probes_received(listening)
            robots_of(api)
            again = probes_received(listening)
            if time.monotonic() - primed < 1.5:  # the machine's speed decides only whether to look again
                break
        assert again == 0, "a second listing probed the robot again"
        schema = api.client.get("/openapi.json").json()
        operation = schema["paths"]["/api/robots"]["get"]
        assert operation["responses"]["200"]["content"]["application/json"]["schema"]["items"]["$ref"].endswith(
            "/RobotPublic"
        )
        assert {"name", "kind", "address", "state", "job_id"} <= set(
            schema["components"]["schemas"]["RobotPublic"]["properties"]
        )
        assert "robot" in schema["components"]["schemas"]["ScrapeParams"]["properties"]


def test_a_job_for_an_unknown_robot_is_refused_with_the_known_robots(robot_settings: Settings) -> None:
    with gated_service(robot_settings) as api:
        response = api.client.post(
            "/api/jobs", json={"kind": "scrape", "params": {**ONE_PASS, "robot": "panda-9"}}, headers=auth("operator")
        )
        assert response.status_code == 422, response.text
        [error] = response.json()["detail"]
        assert error["loc"] == ["body", "params", "robot"]
        assert "'panda-9'" in error["msg"] and all(
            f"'{name}'" in error["msg"] for name in ("sim", "panda-1", "panda-2")
        )
        assert api.client.get("/api/jobs").json()["count"] == 0


def test_a_job_records_its_robot_and_its_worker_gets_the_config(robot_settings: Settings, listener: int) -> None:
    with gated_service(robot_settings) as api:
        try:
            job = api.submit("scrape", {**ONE_PASS, "robot": "panda-2"})
            assert job["robot"] == {"name": "panda-2", "kind": "franka", "address": "127.0.0.1", "port": listener}
            assert "config" not in json.dumps(job)  # the record holds no configuration (it may hold secrets)
            worker_job = json.loads((robot_settings.jobs_dir / job["id"] / "job.json").read_text())
            assert worker_job["robot"]["config"]["connect_timeout_s"] == 2.0
            assert worker_job["params"]["robot"] == "panda-2"
            files = api.client.get(f"/api/jobs/{job['id']}/files").json()
            assert "job.json" not in {file["path"] for file in files}
            sim = api.submit("scrape", ONE_PASS)
            assert sim["robot"] == {"name": "sim", "kind": "sim", "address": None, "port": None}
            train = api.submit("train", {"algo": "sac", "preset": "cpu", "steps": 100})
            assert train["robot"] is None
            for each in (job, sim, train):
                api.post(each["id"], "abort")
        finally:
            for job_dir in robot_settings.jobs_dir.glob("*"):
                (job_dir / "go").touch()
            kill_leftover_workers(robot_settings)


# -- one job per robot ------------------------------------------------------------------------------


def test_a_robot_runs_one_job_at_a_time_and_the_next_one_says_why_it_waits(robot_settings: Settings) -> None:
    settings = robot_settings.model_copy(update={"max_concurrent_jobs": 3})
    with gated_service(settings) as api:
        try:
            first = api.submit("scrape", {**ONE_PASS, "robot": "panda-2"})
            api.wait(first["id"], "running")
            second = api.submit("scrape", {**ONE_PASS, "robot": "panda-2"})
            waiting = wait_for(lambda: (j := api.job(second["id"]))["queue_reason"] and j, what="a waiting reason")
            assert waiting["queue_reason"] == f"waiting for robot panda-2: busy with job {first['id']}"
            # ... a reason a slot would not give: other jobs start meanwhile, on the simulation too
            sim = api.submit("scrape", ONE_PASS)
            api.wait(sim["id"], "running")
            stays_queued(api, second["id"])
            robots = robots_of(api)
            assert robots["panda-2"]["state"] == "busy" and robots["panda-2"]["job_id"] == first["id"]
            assert robots["panda-2"]["queued"] == 1 and robots["sim"]["state"] == "idle"
            listed = api.client.get("/api/jobs?state=queued").json()["items"]
            assert [(j["id"], j["queue_reason"]) for j in listed] == [(second["id"], waiting["queue_reason"])]
            assert "waiting" in [event["kind"] for event in api.events(second["id"])]

            # The first job's worker runs: with no libfranka behind the port, it fails in seconds.
            open_gate(settings, first["id"])
            ended = api.wait(first["id"], "failed", timeout=60)
            assert ended["exit_reason"]
            started = api.wait(second["id"], "running", timeout=30)
            assert started["queue_reason"] is None
            first_events = api.events(first["id"])
            released = next(e for e in first_events if e["kind"] == "robot_released")
            exited = next(e for e in first_events if e["kind"] == "worker_exited")
            assert exited["id"] < released["id"]
            assert started["started_at"] >= released["created_at"]
            assert robots_of(api)["panda-2"]["job_id"] == second["id"]
        finally:
            for job_dir in settings.jobs_dir.glob("*"):
                (job_dir / "go").touch()
            kill_leftover_workers(settings)


def test_a_restart_keeps_the_robot_with_its_job_until_the_worker_has_exited(robot_settings: Settings) -> None:
    try:
        with gated_service(robot_settings) as api:
            first = api.submit("scrape", {**ONE_PASS, "robot": "panda-2"})
            api.wait(first["id"], "running")
            second = api.submit("scrape", {**ONE_PASS, "robot": "panda-2"})
            wait_for(lambda: api.job(second["id"])["queue_reason"], what="a waiting reason")
        # the service is gone, the first job's worker is not: a new life must not start the second
        with gated_service(robot_settings) as api:
            wait_for(lambda: "reattached" in [e["kind"] for e in api.events(first["id"])], what="re-attachment")
            stays_queued(api, second["id"])
            assert robots_of(api)["panda-2"]["job_id"] == first["id"]
            pid = worker_pid(first, robot_settings)
        os.killpg(pid, signal.SIGKILL)  # it dies while no service runs
        assert wait_group_gone(pid)
        with gated_service(robot_settings) as api:
            ended = api.wait(first["id"], "failed", timeout=30)
            assert "while the service was down" in ended["exit_reason"]
            api.wait(second["id"], "running", timeout=30)
            assert robots_of(api)["panda-2"]["job_id"] == second["id"]
    finally:
        for job_dir in robot_settings.jobs_dir.glob("*"):
            (job_dir / "go").touch()
        kill_leftover_workers(robot_settings)


def test_a_queued_job_does_not_start_on_a_robot_configured_otherwise_since(
    tmp_path: Path, robot_settings: Settings
) -> None:
    try:
        with gated_service(robot_settings) as api:
            first = api.submit("scrape", {**ONE_PASS, "robot": "panda-2"})
            api.wait(first["id"], "running", until=lambda j: j["heartbeat_at"] is not None)  # its worker recorded
            second = api.submit("scrape", {**ONE_PASS, "robot": "panda-2"})
            pid = worker_pid(first, robot_settings)
        os.killpg(pid, signal.SIGKILL)
        assert wait_group_gone(pid)
        with socket.create_server(("127.0.0.1", 0)) as elsewhere:
            moved = robots_file(tmp_path / "moved.yml", elsewhere.getsockname()[1])
            # The same store (on PostgreSQL, make_settings would make a fresh database).
            restarted = make_settings(
                robot_settings.data_dir, robots=str(moved), database_url=robot_settings.database_url
            )
            with gated_service(restarted) as api:
                refused = api.wait(second["id"], "failed", timeout=30)
                assert "robot panda-2 is not as it was when this job was submitted" in refused["exit_reason"]
                assert "its address is now" in refused["exit_reason"]
    finally:
        kill_leftover_workers(robot_settings)


def test_of_two_writers_claiming_one_robot_one_wins(tmp_path: Path) -> None:
    """The claim is a compare-and-set on the robot's lease: two supervisors that both saw the robot
    free (a standby taking over, a lock lost a moment ago) cannot both start a job on it."""
    engine = make_engine(f"sqlite:///{tmp_path / 'db.sqlite'}")
    migrate(engine)
    sessions = make_session_factory(engine)
    with sessions() as session:
        for job_id in ("a", "b", "c", "d"):
            create_job(
                session, "scrape", {}, "olive", tmp_path, job_id=job_id, robot="panda-1" if job_id < "c" else "panda-2"
            )
        session.add(RobotLease(name="panda-1", job_id=None))
        session.commit()

    def racing_claims(first: str, second: str, error: type[Exception]) -> None:
        with sessions() as one, sessions() as other:
            mine, theirs = one.get(Job, first), other.get(Job, second)
            assert mine is not None and theirs is not None
            assert leases.claim(one, mine) is None and leases.claim(other, theirs) is None  # both see it free
            one.commit()
            with pytest.raises(error):
                other.commit()

    racing_claims("a", "b", StaleDataError)  # the lease exists: its version decides
    racing_claims("c", "d", IntegrityError)  # the robot's first claim: its primary key decides
    with sessions() as session:
        assert leases.holders(session) == {"panda-1": "a", "panda-2": "c"}
        later = session.get(Job, "b")
        assert later is not None and leases.claim(session, later) == "a"  # busy: who holds it
    engine.dispose()


def test_the_simulation_runs_jobs_side_by_side(robot_settings: Settings) -> None:
    settings = robot_settings.model_copy(update={"max_concurrent_jobs": 2})
    with gated_service(settings) as api:
        try:
            jobs = [api.submit("scrape", {**ONE_PASS, "robot": "sim"}) for _ in range(2)]
            for job in jobs:
                api.wait(job["id"], "running")
            assert robots_of(api)["sim"]["state"] == "idle"
            open_gate(settings, jobs[0]["id"])
            assert api.wait(jobs[0]["id"], "succeeded", timeout=90)["result"]["passes_done"] == 1
        finally:
            for job_dir in settings.jobs_dir.glob("*"):
                (job_dir / "go").touch()
            kill_leftover_workers(settings)


def test_the_probe_says_a_closed_port_is_unreachable_within_its_timeout() -> None:
    import asyncio
    import concurrent.futures

    from server.robots import Robot, RobotProbe

    port = free_port()
    probe = RobotProbe().unreachable(Robot(name="x", kind="franka", address="127.0.0.1", port=port))
    # A thread of its own: an earlier test's browser (Playwright's sync API) may own this thread's loop.
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        reason = pool.submit(asyncio.run, probe).result(timeout=10)  # answered, never hung
    assert reason is not None and f"127.0.0.1:{port}" in reason
