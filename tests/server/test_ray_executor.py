"""The Ray executor on a real cluster on loopback (tests/server/conftest.py's ``ray_cluster``): robots
as the cluster's resources, the robots' nodes in ``GET /api/robots``, a lost node.

The supervision tests (test_supervision.py) run on this executor too; these are what only a cluster
has. The robot is a real franky-sim rig process; its node is the cluster's second node.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest
import yaml

pytest.importorskip("ray", reason="the Ray executor's tests need Ray: pip install -e '.[ray]'")
from server.settings import Settings
from tests.server.conftest import RAY_ROBOT, STUCK_SCRAPE, Api, make_settings, running_service, wait_for, worker_pid
from tests.server.test_training_jobs import TINY

if TYPE_CHECKING:
    from workflows.robots.franka.launch import LoopbackRig

NOWHERE = "panda-nowhere"  # configured in the service, held by no node


@pytest.fixture(scope="module")
def rig() -> Iterator[LoopbackRig]:
    """The robot: a franky-sim rig process on a loopback address of its own."""
    pytest.importorskip("franky_sim", reason="the robot of these tests is a franky-sim rig: pip install -e '.[franka]'")
    from workflows.robots.franka.launch import start_loopback_rig, stop_rig

    started = start_loopback_rig()
    yield started
    stop_rig(started.process)


def robots_file(path: Path, rig: LoopbackRig, names: list[str]) -> Path:
    config = rig.entry()["config"]
    entries = [{"name": name, "kind": "franka", "address": rig.host, "port": 1337, "config": config} for name in names]
    path.write_text(yaml.safe_dump({"robots": entries}))
    return path


@contextmanager
def ray_service(tmp_path: Path, cluster: Any, rig: LoopbackRig, robots: list[str]) -> Iterator[Api]:
    settings = make_settings(
        tmp_path / "data",
        executor="ray",
        ray_address=cluster.address,
        ray_auth_token=cluster.token,
        robots=str(robots_file(tmp_path / "robots.yml", rig, robots)),
        abort_grace_s=30.0,
        ray_place_timeout_s=20.0,
    )
    with running_service(settings) as api:
        yield api


def one_region(robot: str, regions: int = 1) -> dict[str, Any]:
    return {"robot": robot, "policy": "scripted", "regions": 24, "passes": 1, "only_regions": list(range(regions))}


def node_of(job: dict[str, Any], api: Api) -> str:
    """The node a job's worker ran on: its worker id names it (pid:start@node)."""
    from sqlalchemy import create_engine, text

    engine = create_engine(api.settings.sqlalchemy_url)
    with engine.connect() as connection:
        worker = connection.execute(text("select worker_id from jobs where id = :id"), {"id": job["id"]}).scalar()
    engine.dispose()
    assert worker and "@" in worker, worker
    return str(worker.rpartition("@")[2])


def robot_entry(api: Api, name: str) -> dict[str, Any]:
    return next(robot for robot in api.client.get("/api/robots").json() if robot["name"] == name)


def test_a_robot_job_runs_on_the_node_that_holds_the_robot_and_its_files_come_back(
    tmp_path: Path, ray_cluster: Any, rig: LoopbackRig
) -> None:
    with ray_service(tmp_path, ray_cluster, rig, [RAY_ROBOT]) as api:
        robot = robot_entry(api, RAY_ROBOT)
        assert robot["node_connected"] is True and robot["node"]
        job = api.submit("scrape", one_region(RAY_ROBOT))
        done = api.wait(job["id"], "succeeded", timeout=180)
        assert done["result"]["passes_done"] == 1
        assert robot["node"].startswith(node_of(job, api))  # the robot's node, and no other
        wait_for(lambda: "worker_exited" in [e["kind"] for e in api.events(job["id"])], 60, "the worker's exit")
        files = {f["path"] for f in api.client.get(f"/api/jobs/{job['id']}/files").json()}
        assert {"summary.json", "recording.rrd", "messages.jsonl"} <= files  # copied back from the node
        summary = api.client.get(f"/api/jobs/{job['id']}/files/summary.json")
        assert summary.status_code == 200 and summary.json()["passes_done"] == 1
        assert robot_entry(api, RAY_ROBOT)["state"] == "idle"


def test_a_robot_that_no_node_holds_fails_its_job_saying_how_to_add_one(
    tmp_path: Path, ray_cluster: Any, rig: LoopbackRig
) -> None:
    with ray_service(tmp_path, ray_cluster, rig, [NOWHERE]) as api:
        assert robot_entry(api, NOWHERE)["node"] is None
        job = api.submit("scrape", one_region(NOWHERE))
        done = api.wait(job["id"], "failed", timeout=60)
        assert f"no node of the Ray cluster holds robot {NOWHERE}" in done["exit_reason"]
        assert "--resources" in done["exit_reason"]


def test_a_lost_node_fails_its_job_and_the_service_and_other_jobs_carry_on(
    tmp_path: Path, ray_cluster: Any, rig: LoopbackRig
) -> None:
    lost_robot = "panda-lost"
    with ray_service(tmp_path, ray_cluster, rig, [lost_robot]) as api:
        other = api.submit("scrape", STUCK_SCRAPE)  # a simulated run, on a node that stays
        api.wait(other["id"], "needs_attention")
        (node,) = ray_cluster.add_nodes({"lost-node": [lost_robot]})
        wait_for(lambda: robot_entry(api, lost_robot)["node_connected"], 60, "the new node")
        job = api.submit("scrape", one_region(lost_robot, regions=24))
        api.wait(job["id"], "running", until=lambda j: j["progress"].get("run_state") == "scraping", timeout=180)
        node.kill()
        done = api.wait(job["id"], "failed", timeout=120)
        assert "node lost" in done["exit_reason"]
        assert robot_entry(api, lost_robot)["node_connected"] is False
        assert api.job(other["id"])["state"] == "needs_attention"  # the other job is untouched
        assert api.post(other["id"], "reset").status_code == 200
        assert api.wait(other["id"], "succeeded")["result"]["passes_done"] == 2
        assert api.client.get("/api/health").status_code == 200


def test_an_experiments_seeds_run_on_both_nodes_and_are_aggregated(tmp_path: Path, ray_cluster: Any) -> None:
    settings = make_settings(
        tmp_path / "data", executor="ray", ray_address=ray_cluster.address, ray_auth_token=ray_cluster.token
    )
    with running_service(settings) as api:
        job = api.submit("train", {**TINY, "seeds": [0, 1, 2, 3]})
        done = api.wait(job["id"], "succeeded", timeout=600)
        assert done["exit_reason"] == "4 seeds trained"
        nodes = done["result"]["nodes"]  # the job record says which seed ran where
        assert set(nodes) == {"0", "1", "2", "3"}
        assert len(set(nodes.values())) == 2, nodes  # spread over the head and the second node
        assert [row["seed"] for row in done["result"]["table"]] == ["seed_0", "seed_1", "seed_2", "seed_3"]
        metrics = api.client.get(f"/api/jobs/{job['id']}/metrics").json()
        assert [point["n"] for point in metrics["mean"]["success_rate"]] == [4, 4]  # aggregated as locally
        wait_for(lambda: "worker_exited" in [e["kind"] for e in api.events(job["id"])], 60, "the worker's exit")
        files = {f["path"] for f in api.client.get(f"/api/jobs/{job['id']}/files").json()}
        assert {"curve.png", "aggregate.json", "seed_0/policy.zip", "seed_3/metrics.jsonl"} <= files

        # A seed's policy, evaluated on the cluster: its file goes to the node with the job (a node
        # need not see the service's disk), and comes back with the job's files.
        evaluation = api.submit("evaluate", {"policy": f"job:{job['id']}/seed:2", "episodes": 1})
        assert api.wait(evaluation["id"], "succeeded", timeout=300)["result"]["episodes"] == 1
        wait_for(lambda: "worker_exited" in [e["kind"] for e in api.events(evaluation["id"])], 60, "its exit")
        shipped = api.client.get(f"/api/jobs/{evaluation['id']}/files/input_policy.zip")
        assert shipped.status_code == 200
        assert shipped.content == api.client.get(f"/api/jobs/{job['id']}/files/seed_2/policy.zip").content


def _runs_a_seed(node: Any) -> bool:
    """Whether a seed of an experiment (a ``scrapelab train`` process) runs in ``node``'s directory."""
    marker = str(node.temp_dir)
    for entry in Path("/proc").iterdir():
        try:
            cmdline = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        if "scrapelab.cli" in cmdline and "train" in cmdline and any(arg.startswith(marker) for arg in cmdline):
            return True
    return False


def test_an_experiment_whose_node_is_lost_fails_saying_node_lost(tmp_path: Path, ray_cluster: Any) -> None:
    """A node that ran seeds of an experiment (or the experiment's own worker) dies: the job fails
    naming the lost node, not as a worker that stopped responding."""
    (node,) = ray_cluster.add_nodes({"seed-node": []})
    settings = make_settings(
        tmp_path / "data", executor="ray", ray_address=ray_cluster.address, ray_auth_token=ray_cluster.token
    )
    with running_service(settings) as api:
        job = api.submit("train", {**TINY, "steps": 1_000, "seeds": [0, 1, 2, 3]})
        wait_for(lambda: _runs_a_seed(node), 300, "a seed on the node to lose")
        node.kill()
        done = api.wait(job["id"], "failed", timeout=900)  # the other seeds train to their end first
    assert "node lost" in done["exit_reason"], done["exit_reason"]
    # Not taken for a hung worker (Ray's own words for the node's death may speak of its heartbeats).
    assert "stopped responding" not in done["exit_reason"], done["exit_reason"]


def _parent(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat[stat.rindex(")") + 2 :].split()[1])


def test_a_restarted_service_whose_job_host_does_not_answer_follows_the_job_and_loses_nothing(
    tmp_path: Path, ray_cluster: Any, caplog: pytest.LogCaptureFixture
) -> None:
    """The service restarts while a job's Ray host (its actor's process, here held stopped) does not
    answer: the job is still re-attached and followed (not left unsupervised until the next restart),
    nothing is logged as a bug, and once the host answers the operator's reset runs it to its end."""
    settings = make_settings(
        tmp_path / "data", executor="ray", ray_address=ray_cluster.address, ray_auth_token=ray_cluster.token
    )
    with running_service(settings) as api:
        job = api.submit("scrape", STUCK_SCRAPE)
        api.wait(job["id"], "needs_attention")
        host = _parent(worker_pid(job, settings))  # the actor's process, which started the worker
    os.kill(host, signal.SIGSTOP)
    try:
        with caplog.at_level(logging.WARNING, logger="scrapelab"), running_service(settings) as api:
            wait_for(lambda: "reattached" in [e["kind"] for e in api.events(job["id"])], 120, "the re-attach")
            os.kill(host, signal.SIGCONT)
            wait_for(lambda: not api.client.get("/api/health").json()["problems"], 120, "a health without problems")
            assert api.post(job["id"], "reset").status_code == 200
            done = api.wait(job["id"], "succeeded", timeout=180)
            assert done["result"]["passes_done"] == 2
    finally:
        with suppress(ProcessLookupError):  # the host of a job that has ended goes away
            os.kill(host, signal.SIGCONT)
    traced = [record.getMessage() for record in caplog.records if record.exc_info]
    assert not traced, traced  # a host that is slow to answer is not a bug to trace


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def test_a_host_left_behind_by_an_ended_job_is_released_so_its_robot_takes_the_next_job(
    tmp_path: Path, ray_cluster: Any, rig: LoopbackRig
) -> None:
    """A service that stops between a robot job's end (its robot's lease let go with it) and its
    worker's exit (still closing its viewers) left the job's Ray actor behind: nothing followed an
    ended job, and the actor held its node's process and the robot's resource, so that no later job
    on the robot could be placed (the soak's "no node of the Ray cluster could take the job within
    60 s"). The next service follows that host until its worker exits; the next job on the robot
    waits for it, saying why, and then runs."""
    from sqlalchemy import create_engine, text

    with ray_service(tmp_path, ray_cluster, rig, [RAY_ROBOT]) as api:
        job = api.submit("scrape", one_region(RAY_ROBOT, regions=24))  # minutes long on the rig
        api.wait(job["id"], "running", until=lambda j: j["progress"].get("run_state") == "scraping", timeout=180)
        pid = worker_pid(job, api.settings)
        settings = api.settings
    # The store as that service left it: the job's end recorded, its robot let go, its worker still there.
    engine = create_engine(settings.sqlalchemy_url)
    with engine.begin() as connection:
        connection.execute(
            text(
                "update jobs set state = 'aborted', exit_reason = 'aborted by olive (stopped on request)', "
                "finished_at = :at where id = :id"
            ),
            {"id": job["id"], "at": datetime.now(UTC).replace(tzinfo=None)},
        )
        connection.execute(text("update robot_leases set job_id = null, since = null where job_id = :id"), job)
    engine.dispose()
    assert _alive(pid)
    with ray_service(tmp_path, ray_cluster, rig, [RAY_ROBOT]) as api:
        after = api.submit("scrape", one_region(RAY_ROBOT))
        done = api.wait(after["id"], "succeeded", timeout=300)
        assert done["result"]["passes_done"] == 1  # the robot took the next job
        waited = [e["message"] for e in api.events(after["id"]) if e["kind"] == "waiting"]
        assert any("still held on the Ray cluster" in message for message in waited), waited
        assert not _alive(pid)  # the lingering worker was stopped, and its host removed
        assert job["id"] not in api.client.app.state.supervisor.executor.leftover_hosts()
        assert api.job(job["id"])["state"] == "aborted"  # the ended job's record is as it was
        assert "worker.log" in {f["path"] for f in api.client.get(f"/api/jobs/{job['id']}/files").json()}


def test_the_loopback_cluster_admits_only_a_client_with_its_token(ray_cluster: Any) -> None:
    """Ray's servers listen on every interface whatever ``--node-ip-address`` says, so the loopback
    cluster runs with Ray's token authentication: a client without its token is refused (the
    service's driver, which has it, runs every other test of this module)."""
    script = "import ray, sys; ray.init(address=sys.argv[1]); print('connected to', len(ray.nodes()), 'nodes')"
    bare = {key: value for key, value in os.environ.items() if not key.startswith("RAY_AUTH")}
    refused = subprocess.run(
        [sys.executable, "-c", script, ray_cluster.address],
        # No token (nor ~/.ray/auth_token); and 2 tries to connect, not Ray's 20 a second apart.
        env={**bare, "RAY_AUTH_MODE": "disabled", "HOME": str(ray_cluster.root), "RAY_NUM_REDIS_GET_RETRIES": "2"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert refused.returncode != 0 and "connected to" not in refused.stdout, refused.stdout
    assert "Failed to connect to Ray cluster" in refused.stderr, refused.stderr[-2000:]
    admitted = subprocess.run(
        [sys.executable, "-c", script, ray_cluster.address],
        env={**bare, **ray_cluster.client_env},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert admitted.returncode == 0 and "connected to" in admitted.stdout, admitted.stderr[-2000:]


def test_the_ray_executor_is_refused_without_the_clusters_address(tmp_path: Path) -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="SCRAPELAB_RAY_ADDRESS"):
        make_settings(tmp_path / "data", executor="ray")
    assert Settings(data_dir=tmp_path / "data").executor == "local"  # the default is unchanged
