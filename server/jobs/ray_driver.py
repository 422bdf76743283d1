"""The service's Ray driver: ``python -m server.jobs.ray_driver <address> <namespace>``, a process of
its own beside the web process, which it serves over its stdin and stdout (one JSON object a line).

Why a process of its own: ``ray.init`` installs its own SIGTERM handler in the process that calls
it, and keeps threads and sockets of its own there; in uvicorn's process it would take over the
service's shutdown. The web process talks to this one through ray_executor.py's ``DriverClient``
and never imports Ray. When the service stops, this process sees its stdin close and exits; the
jobs' hosts are detached actors and outlive it, and the next driver finds them again by name.

Requests: ``{"op": ..., "args": {...}}``; answers: ``{"ok": true, "value": ...}`` or
``{"ok": false, "error": ..., "gone": bool}`` (gone: the job has no host on the cluster any more).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import sys
from pathlib import Path
from typing import Any, BinaryIO

import ray
from ray.exceptions import ActorUnavailableError, GetTimeoutError, RayActorError

from server.jobs import channel
from server.jobs.ray_host import JobHost, job_inputs
from workflows.files import write_atomically

CALL_TIMEOUT_S = 10.0
CHUNK = 8 << 20
logger = logging.getLogger("scrapelab.ray_driver")


class HostGone(LookupError):
    """The job has no host on the cluster: it was removed after its end, or never made."""


class Unreachable(RuntimeError):
    """The job's host does not answer now (its node is slow or cut off, not yet known to be lost)."""


def actor_name(job_id: str) -> str:
    return f"scrapelab-job-{job_id}"


class RemoteHost(JobHost):
    """The host, told which node it is on (Ray places it; only it can know)."""

    def __init__(self, job_id: str) -> None:
        super().__init__(job_id, ray.get_runtime_context().get_node_id())

    def start(self, job: dict[str, Any], env: dict[str, str], inputs: dict[str, bytes] | None = None) -> str:
        """The worker is told its cluster: an experiment spreads its seeds over it (training/ray_seeds.py)."""
        context = ray.get_runtime_context()
        cluster = {"SCRAPELAB_RAY_ADDRESS": context.gcs_address, "SCRAPELAB_RAY_NAMESPACE": context.namespace}
        return super().start(job, {**env, **cluster}, inputs)


class Driver:
    def __init__(self, address: str, namespace: str) -> None:
        ray.init(
            address=address,
            namespace=namespace,
            log_to_driver=False,
            logging_level=logging.WARNING,
        )
        self.namespace = namespace
        self.host_class = ray.remote(RemoteHost)
        self.hosts: dict[str, Any] = {}
        self.died: dict[str, str] = {}  # per job: how its host died, as Ray said when a call found it dead

    # -- hosts ----------------------------------------------------------------------------------
    def _host(self, job_id: str) -> Any:
        host = self.hosts.get(job_id)
        if host is None:
            try:
                host = ray.get_actor(actor_name(job_id), namespace=self.namespace)
            except ValueError as err:
                raise HostGone(f"job {job_id} has no host on the Ray cluster") from err
            self.hosts[job_id] = host
        return host

    def _call(self, job_id: str, method: str, *args: Any, timeout: float = CALL_TIMEOUT_S) -> Any:
        host = self._host(job_id)
        try:
            return ray.get(getattr(host, method).remote(*args), timeout=timeout)
        except ActorUnavailableError as err:  # its node does not answer (yet): not known to be dead
            raise Unreachable(f"the Ray host of job {job_id} does not answer: {err}") from err
        except GetTimeoutError:  # its host (or its node) is too slow or stopped: not known to be dead
            raise Unreachable(f"the Ray host of job {job_id} did not answer within {timeout:.0f} s") from None
        except RayActorError as err:
            self.hosts.pop(job_id, None)
            self.died[job_id] = lost_reason(err)  # a dead actor's name is gone: its cause is kept here
            raise

    def launch(
        self, job_id: str, job: dict[str, Any], env: dict[str, str], resources: dict[str, float], place_timeout_s: float
    ) -> str:
        missing = [name for name in resources if not self._offered(name)]
        if missing:
            robot = missing[0].removeprefix("robot:")
            raise RuntimeError(
                f"no node of the Ray cluster holds robot {robot}: start one on the machine cabled to it with "
                f"ray start --address=<head>:6379 --resources='{{\"{missing[0]}\": 1}}'"
            )
        options: dict[str, Any] = {
            "name": actor_name(job_id),
            "namespace": self.namespace,
            "lifetime": "detached",
            "get_if_exists": True,
            "num_cpus": 0,
            "max_restarts": 0,  # a host that died had a worker: never start a second one
            "max_task_retries": 0,
            "resources": resources,
        }
        if not resources:  # a job that needs no particular node goes where the fewest are
            options["scheduling_strategy"] = "SPREAD"
        host: Any = self.host_class.options(**options).remote(job_id)
        self.hosts[job_id] = host
        try:
            inputs = job_inputs(job)  # read here, on the service's machine, for the node
            return str(ray.get(host.start.remote(job, env, inputs), timeout=place_timeout_s))
        except RayActorError as err:  # its node died under it as it started (or its host did)
            self.hosts.pop(job_id, None)
            raise RuntimeError(f"the job's Ray host died as it started the worker: {lost_reason(err)}") from None
        except GetTimeoutError:
            ray.kill(host, no_restart=True)
            self.hosts.pop(job_id, None)
            needs = ", ".join(resources) or "a node"
            raise RuntimeError(
                f"no node of the Ray cluster could take the job within {place_timeout_s:.0f} s (it needs {needs})"
            ) from None

    def resource_free(self, resource: str) -> bool:
        """Whether a job that needs ``resource`` could be placed now: a node offers it and none of
        its units is held (one not offered at all is the launch's error to give)."""
        if not self._offered(resource):
            return True
        return float(ray.available_resources().get(resource, 0.0)) >= 1.0

    def _offered(self, resource: str) -> bool:
        return any(node["Alive"] and node["Resources"].get(resource, 0) >= 1 for node in ray.nodes())

    def attach(self, job_id: str) -> str | None:
        try:
            return self._call(job_id, "read_worker_id")  # type: ignore[no-any-return]
        except (HostGone, RayActorError):
            return None  # an Unreachable host is raised: asked again, not taken as gone

    def poll(self, job_id: str) -> dict[str, Any] | None:
        try:
            return self._call(job_id, "poll")  # type: ignore[no-any-return]
        except RayActorError as err:
            return {"code": None, "signal": None, "lost": lost_reason(err)}
        except HostGone:
            why = self.died.get(job_id, "its Ray host is gone (removed from the cluster)")
            return {"code": None, "signal": None, "lost": why}

    def collect(self, job_id: str, run_dir: str, remove: bool = True) -> dict[str, int]:
        """Copy the job's files from its node into the service's ``run_dir``; then, with ``remove``
        (its worker has exited), remove its host and the node's copy."""
        dest = Path(run_dir)
        copied = size = 0
        for relative, length in self._call(job_id, "list_files"):
            if relative == channel.JOB_FILE:  # the service's own, written before the launch
                continue
            target = dest / relative

            def write(tmp: str, relative: str = relative, length: int = length) -> None:
                with open(tmp, "wb") as handle:
                    self._copy(job_id, relative, length, handle)

            write_atomically(target, write)
            copied, size = copied + 1, size + length
        if remove:
            self.remove(job_id)
        return {"files": copied, "bytes": size}

    def _copy(self, job_id: str, relative: str, length: int, handle: BinaryIO) -> None:
        offset = 0
        while offset < length:
            chunk = self._call(job_id, "read_chunk", relative, offset, CHUNK, timeout=120.0)
            if not chunk:
                break
            handle.write(chunk)
            offset += len(chunk)

    def remove(self, job_id: str) -> None:
        try:
            self._call(job_id, "remove")
            ray.kill(self._host(job_id), no_restart=True)
        except (HostGone, RayActorError):
            pass
        self.hosts.pop(job_id, None)

    def host_jobs(self) -> list[str]:
        """The jobs that have a host on the cluster (placed or still waiting for a node)."""
        prefix = actor_name("")
        return [
            actor["name"].removeprefix(prefix)
            for actor in ray.util.list_named_actors(all_namespaces=True)
            if actor["namespace"] == self.namespace and actor["name"].startswith(prefix)
        ]

    def release(self, job_id: str, run_dir: str) -> None:
        """A host left behind by a job whose end is recorded: its worker (if it still runs) is
        killed, its files come back, and it goes. One that does not answer (never placed: it
        waits for a node) goes all the same: its job has ended."""
        try:
            if self._call(job_id, "poll") is None:
                self._call(job_id, "send_signal", int(signal.SIGKILL))
            self.collect(job_id, run_dir, remove=True)
        except HostGone:
            pass
        except (Unreachable, RayActorError):
            with contextlib.suppress(HostGone, ValueError):
                ray.kill(self._host(job_id), no_restart=True)
        self.hosts.pop(job_id, None)

    def nodes(self) -> list[dict[str, Any]]:
        return [
            {
                "node_id": node["NodeID"],
                "address": node["NodeManagerAddress"],
                "alive": bool(node["Alive"]),
                "resources": node.get("Resources", {}),
            }
            for node in ray.nodes()
        ]

    # -- the files of channel.py, from the job's node -------------------------------------------
    def call(self, job_id: str, method: str, args: list[Any]) -> Any:
        if method not in {
            "read_messages",
            "send_wire",
            "heartbeat_age",
            "read_exit",
            "read_worker_id",
            "log_tail",
            "send_signal",
        }:
            raise ValueError(f"no host method {method!r}")
        return self._call(job_id, method, *args)


def lost_reason(err: RayActorError) -> str:
    text = str(err)
    if "node has died" in text or "NODE_DIED" in text:
        detail = next((line.strip() for line in text.splitlines() if "node was terminated" in line), "")
        return "node lost: the Ray node that ran it died" + (f" ({detail})" if detail else "")
    return f"its Ray host died: {text.strip().splitlines()[0] if text.strip() else type(err).__name__}"


def serve(driver: Driver, requests: BinaryIO, answers: BinaryIO) -> None:
    for line in requests:
        try:
            request = json.loads(line)
            value = getattr(driver, request["op"])(**request.get("args", {}))
            answer: dict[str, Any] = {"ok": True, "value": value}
        except HostGone as err:
            answer = {"ok": False, "gone": True, "error": str(err)}
        except Exception as err:  # the request's failure, not the driver's: the next one is served
            answer = {"ok": False, "gone": False, "error": f"{type(err).__name__}: {err}"}
        try:
            answers.write(json.dumps(answer, default=str).encode() + b"\n")
            answers.flush()
        except BrokenPipeError:  # the service has gone (killed mid-request): so does its driver
            return


def main(argv: list[str]) -> int:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    address, namespace = argv
    # Answers go to the original stdout; whatever Ray or a library prints goes to stderr instead.
    answers = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    driver = Driver(address, namespace)
    answers.write(b'{"ok": true, "value": "ready"}\n')
    answers.flush()
    serve(driver, sys.stdin.buffer, answers)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
