"""Workers on a Ray cluster (``SCRAPELAB_EXECUTOR=ray``), behind the protocols of executor.py and
transport.py: nothing above them changes.

Each job gets a detached actor named after its id (ray_host.py) on the node it needs: a scraping
run for robot R on the node that offers the custom resource ``robot:R`` (and on no other; Ray gives
the resource to one job at a time, as the service's robot leases do), any other job where the
fewest run. The actor starts the worker in its own process group in a directory of that node and
serves that directory's files; the service shares no filesystem with the node. When the worker has
ended, every file of its directory (models, ``recording.rrd``, ``summary.json``, the channel's own)
is copied back into the service's job directory and the actor is removed, so the service serves
the job's files and records as it does for a local worker. A restarted service finds a running
job's actor again by the job's id.

The web process never imports Ray: it speaks to a driver of its own (ray_driver.py) over a pipe.
"""

from __future__ import annotations

import json
import logging
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from server.jobs import channel
from server.jobs.executor import ExecutorUnavailable, ExitStatus
from server.jobs.transport import JobDirectory
from workflows.messages import Command, to_wire

logger = logging.getLogger("scrapelab.ray")

DRIVER_START_S = 60.0
CALL_TIMEOUT_S = 30.0
COLLECT_TIMEOUT_S = 600.0
# The cluster unreachable this long (its head lost): the jobs on it are taken as lost. Ray's raylets
# give up on a lost head after 60 s (gcs_rpc_server_reconnect_timeout_s), and their workers with them.
UNREACHABLE_LOST_S = 90.0


def auth_environ(token: str) -> dict[str, str]:
    """What puts a Ray process in token mode with ``token`` (every node and client of a cluster)."""
    return {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": token}


class RayUnavailable(ExecutorUnavailable):
    """The driver could not reach the cluster (or did not answer in time)."""


class HostGone(LookupError):
    """The job has no actor on the cluster: its files, if any, are in the service's directory."""


class DriverClient:
    """The web process's end of the driver's pipe: one request at a time, restarted when it dies."""

    def __init__(
        self, address: str, namespace: str, python: str = sys.executable, auth_token: str | None = None
    ) -> None:
        self.command = [python, "-m", "server.jobs.ray_driver", address, namespace]
        # The cluster's token, for the driver alone (Ray reads it from its environment): not the
        # web process's environment, which every job's worker would inherit.
        self.env = {**os.environ, **auth_environ(auth_token)} if auth_token else None
        self._process: subprocess.Popen[bytes] | None = None
        self._lock = threading.Lock()

    def request(self, op: str, timeout: float = CALL_TIMEOUT_S, **args: Any) -> Any:
        with self._lock:
            process = self._running()
            assert process.stdin is not None
            try:
                process.stdin.write(json.dumps({"op": op, "args": args}).encode() + b"\n")
                process.stdin.flush()
                line = self._answer(process, timeout)
            except (OSError, RayUnavailable) as err:
                self._stop(process)
                raise RayUnavailable(f"the Ray driver failed ({err}): it is started again on the next request") from err
        answer = json.loads(line)
        if answer["ok"]:
            return answer["value"]
        if answer.get("gone"):
            raise HostGone(answer["error"])
        raise RayUnavailable(answer["error"])

    def _running(self) -> subprocess.Popen[bytes]:
        if self._process is not None and self._process.poll() is None:
            return self._process
        process = subprocess.Popen(
            self.command,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=None,  # the service's log
            start_new_session=True,  # a Ctrl-C of the service reaches it through its stdin only
            close_fds=True,
            env=self.env,
        )
        try:
            ready = self._answer(process, DRIVER_START_S)
        except RayUnavailable:
            self._stop(process)
            raise
        if not json.loads(ready).get("ok"):
            self._stop(process)
            raise RayUnavailable(f"the Ray driver did not start: {ready!r}")
        self._process = process
        return process

    def _answer(self, process: subprocess.Popen[bytes], timeout: float) -> bytes:
        assert process.stdout is not None
        ready, _, _ = select.select([process.stdout], [], [], timeout)
        line = process.stdout.readline() if ready else b""
        if not line:
            code = process.poll()
            why = f"it exited with code {code}" if code is not None else f"no answer within {timeout:.0f} s"
            raise RayUnavailable(f"the Ray driver did not answer: {why} (is the cluster at its address up?)")
        return line

    def _stop(self, process: subprocess.Popen[bytes]) -> None:
        if process.poll() is None:
            process.kill()
        process.wait()
        if process is self._process:
            self._process = None

    def close(self) -> None:
        with self._lock:
            if self._process is not None:
                assert self._process.stdin is not None
                self._process.stdin.close()  # it exits on end of input
                try:
                    self._process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    self._stop(self._process)
                self._process = None


def robot_resources(job: dict[str, Any]) -> dict[str, float]:
    """What a job needs of a node: a real robot's resource (the simulation runs anywhere)."""
    robot = job.get("robot")
    if robot is None or robot.get("kind") == "sim":
        return {}
    return {f"robot:{robot['name']}": 1.0}


class RayExecutor:
    name = "ray"

    def __init__(
        self, address: str, namespace: str = "scrapelab", place_timeout_s: float = 30.0, auth_token: str | None = None
    ) -> None:
        self.address = address
        self.driver = DriverClient(address, namespace, auth_token=auth_token)
        self.place_timeout_s = place_timeout_s
        self._seen: dict[str, float] = {}  # per job: when the cluster last answered for it
        self._robot_nodes: dict[str, dict[str, Any]] = {}  # the last node seen to hold each robot
        self.reported: set[str] = set()  # jobs whose files were copied back when they reported their end

    def launch(self, job_id: str, run_dir: Path, env: dict[str, str]) -> RayWorker:
        job = channel.read_job_file(run_dir)
        worker_id = self.driver.request(
            "launch",
            timeout=self.place_timeout_s + CALL_TIMEOUT_S,
            job_id=job_id,
            job=job,
            env=env,
            resources=robot_resources(job),
            place_timeout_s=self.place_timeout_s,
        )
        channel.write_worker_id(run_dir, worker_id)  # where a restarted service finds it too
        return RayWorker(self, job_id, str(worker_id), run_dir)

    def attach(self, worker_id: str, run_dir: Path) -> RayWorker | None:
        try:
            found = self.driver.request("attach", job_id=run_dir.name)
        except RayUnavailable as err:
            if not worker_id:
                raise  # which worker, if any, is not known yet: the supervisor asks again
            # Its host does not answer now (a slow or cut-off node): the recorded worker is followed,
            # and its poll says when it ended, or takes it as lost after UNREACHABLE_LOST_S.
            logger.warning(
                "job %s: its Ray host does not answer (%s): following worker %s", run_dir.name, err, worker_id
            )
            return RayWorker(self, run_dir.name, worker_id, run_dir)
        if found is None:
            return None
        return RayWorker(self, run_dir.name, str(found), run_dir)

    def leftover_hosts(self) -> list[str]:
        return list(self.driver.request("host_jobs"))

    def release(self, job_id: str, run_dir: Path) -> None:
        self.driver.request("release", timeout=COLLECT_TIMEOUT_S, job_id=job_id, run_dir=str(run_dir.resolve()))

    def robot_held(self, robot: str) -> str | None:
        if self.driver.request("resource_free", resource=f"robot:{robot}"):
            return None
        return (
            f"robot {robot} is still held on the Ray cluster by the host of another job (one that has "
            "ended lets go once its worker has exited): it starts then"
        )

    def transport(self, run_dir: Path) -> RayTransport:
        return RayTransport(self, run_dir)

    def robot_nodes(self) -> dict[str, dict[str, Any]]:
        """Per robot: the node that offers its resource (address, connected). A robot whose node
        was lost (Ray lists a dead node without its resources) keeps that node, not connected."""
        alive: dict[str, dict[str, Any]] = {}
        for node in self.driver.request("nodes"):
            for resource in node["resources"] if node["alive"] else ():
                if resource.startswith("robot:"):
                    entry = {"node": node["node_id"], "address": node["address"], "connected": True}
                    alive[resource.removeprefix("robot:")] = entry
        for name, entry in self._robot_nodes.items():
            if name not in alive:
                self._robot_nodes[name] = {**entry, "connected": False}
        self._robot_nodes.update(alive)
        return dict(self._robot_nodes)

    def close(self) -> None:
        self.driver.close()

    def answered(self, job_id: str) -> None:
        self._seen[job_id] = time.monotonic()

    def unreachable_for(self, job_id: str) -> float:
        return time.monotonic() - self._seen.setdefault(job_id, time.monotonic())


class RayWorker:
    """A job's worker on the cluster, through its actor."""

    def __init__(self, executor: RayExecutor, job_id: str, worker_id: str, run_dir: Path) -> None:
        self.executor = executor
        self.job_id = job_id
        self.worker_id = worker_id
        self.run_dir = run_dir
        self._status: ExitStatus | None = None

    def poll(self) -> ExitStatus | None:
        if self._status is not None:
            return self._status
        try:
            ended = self.executor.driver.request("poll", job_id=self.job_id)
        except RayUnavailable as err:
            waited = self.executor.unreachable_for(self.job_id)
            if waited < UNREACHABLE_LOST_S:
                return None  # not known: asked again next round
            ended = {"code": None, "signal": None, "lost": f"the Ray cluster is unreachable ({err})"}
        self.executor.answered(self.job_id)
        if ended is None:
            return None
        if ended.get("lost"):
            status = ExitStatus(code=None, known=False, cause=ended["lost"])
        else:
            status = ExitStatus(code=ended["code"], signal=ended["signal"])
            self._collect()
        self._status = status
        return status

    def _collect(self) -> None:
        """The worker has ended: its files come back to the service's directory, its actor goes."""
        try:
            self.executor.driver.request(
                "collect", timeout=COLLECT_TIMEOUT_S, job_id=self.job_id, run_dir=str(self.run_dir.resolve())
            )
        except (RayUnavailable, HostGone) as err:
            logger.error("job %s: its files could not be copied back from its node: %s", self.job_id, err)
        self.executor.reported.discard(self.job_id)

    def send_signal(self, sig: signal.Signals) -> None:
        if self._status is None:
            try:
                self.executor.driver.request("call", job_id=self.job_id, method="send_signal", args=[int(sig)])
            except (RayUnavailable, HostGone) as err:
                logger.warning("job %s: %s could not be delivered: %s", self.job_id, sig.name, err)

    def __repr__(self) -> str:
        return f"RayWorker({self.job_id}, {self.worker_id})"


class RayTransport:
    """A job's link through its actor; once the actor is gone, through the files copied back."""

    def __init__(self, executor: RayExecutor, run_dir: Path) -> None:
        self.executor = executor
        self.run_dir = run_dir
        self.job_id = run_dir.name
        self.local = JobDirectory(run_dir)

    def _call(self, method: str, *args: Any) -> Any:
        value = self.executor.driver.request("call", job_id=self.job_id, method=method, args=list(args))
        self.executor.answered(self.job_id)
        return value

    def read_messages(self, offset: int) -> tuple[list[dict[str, Any]], int]:
        try:
            lines, end = self._call("read_messages", offset)
        except HostGone:
            return self.local.read_messages(offset)
        except RayUnavailable:
            return [], offset  # nothing new heard: read again next round
        return lines, int(end)

    def send_command(self, command: Command) -> None:
        try:
            self._call("send_wire", to_wire(command))
        except HostGone:
            self.local.send_command(command)
        except RayUnavailable as err:
            raise OSError(f"the command could not reach the job's node: {err}") from err

    def heartbeat_age(self) -> float | None:
        try:
            age = self._call("heartbeat_age")
        except HostGone:
            # Its files came back with its end, heartbeat included; with none here its node was
            # lost with them: the age is the time since the cluster last answered for the job, not
            # since the job's start, so that the poll, which names the lost node, says why it ended.
            local = self.local.heartbeat_age()
            return local if local is not None else self.executor.unreachable_for(self.job_id)
        except RayUnavailable:
            return self.executor.unreachable_for(self.job_id)
        return None if age is None else float(age)

    def read_exit(self) -> dict[str, Any] | None:
        """The worker's exit record; the first time it is seen, the job's files come back first, so
        that a job that has ended has its artifacts in the service's directory, as a local one."""
        try:
            record = self._call("read_exit")
            if isinstance(record, dict) and self.job_id not in self.executor.reported:
                self.executor.driver.request(
                    "collect",
                    timeout=COLLECT_TIMEOUT_S,
                    job_id=self.job_id,
                    run_dir=str(self.run_dir.resolve()),
                    remove=False,
                )
                self.executor.reported.add(self.job_id)
        except HostGone:
            return self.local.read_exit()
        except RayUnavailable:
            return None  # asked again next round
        return record if isinstance(record, dict) else None

    def read_worker_id(self) -> str | None:
        return self.local.read_worker_id()  # written by the launch, in the service's directory

    def log_tail(self, lines: int = 1) -> str:
        try:
            return str(self._call("log_tail", lines))
        except (HostGone, RayUnavailable):
            return self.local.log_tail(lines)
