"""A Ray cluster on this machine's loopback: a head, and nodes that each hold robots, every one in a
temporary directory of its own. For the tests, the benchmark (benchmarks/ray_overhead.py) and trying
``SCRAPELAB_EXECUTOR=ray`` on one machine; a lab's cluster is started as the README says.

It stops what it started and nothing else: the process groups of its own nodes (``ray stop`` would
end every Ray process of the machine, a developer's own cluster too).

**What listens where.** Every node is given ``--node-ip-address=127.0.0.1`` and announces itself
there, but Ray's own servers (the head's GCS, each raylet and object manager, the dashboard agent,
the runtime-env agent and metrics exporter) bind every interface of the machine, whatever address
they are given: Ray has no setting that keeps them on one. So the cluster runs with Ray's token
authentication on (``RAY_AUTH_MODE=token``, a token of its own, :attr:`LoopbackCluster.token`):
a client without the token is refused by every one of its RPC and HTTP entry points. A firewall that
keeps the machine's Ray ports to itself is still the lab's to set (the README says which).
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from server.jobs.ray_executor import auth_environ
from server.jobs.ray_host import NODE_JOBS_DIR


def free_port() -> int:
    """A port free on loopback now (jobs/ may not import the service's telemetry, which has one too)."""
    return free_ports(1)[0]


def free_ports(count: int, taken: set[int] | None = None) -> list[int]:
    """``count`` distinct ports free on loopback now, none of ``taken``: their sockets are held open
    together while they are picked (one closed before the next is bound may be handed out again,
    and Ray refuses two components on one port)."""
    sockets: list[socket.socket] = []
    ports: list[int] = []
    try:
        while len(ports) < count:
            sock = socket.socket()
            sockets.append(sock)
            sock.bind(("127.0.0.1", 0))
            port = int(sock.getsockname()[1])
            if port not in (taken or set()) and port not in ports:
                ports.append(port)
    finally:
        for sock in sockets:
            sock.close()
    return ports


LOOPBACK_ENV = {
    # Nodes found dead within seconds, not Ray's default ~30 s: a lost robot node fails its job quickly.
    "RAY_health_check_period_ms": "1000",
    "RAY_health_check_failure_threshold": "3",
}


def _ray_cli() -> str:
    beside = Path(sys.executable).with_name("ray")
    return str(beside) if beside.exists() else "ray"


@dataclass
class LoopbackNode:
    temp_dir: Path
    resources: dict[str, float]

    def processes(self) -> set[int]:
        """This node's processes: those that name its temporary directory in their command line or
        environment (the raylet passes its environment to the node's workers, and they to theirs)."""
        found = set()
        marker = str(self.temp_dir).encode()
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit() or int(entry.name) == os.getpid():
                continue
            with contextlib.suppress(OSError):
                if marker in (entry / "cmdline").read_bytes() or marker in (entry / "environ").read_bytes():
                    found.add(int(entry.name))
        return found

    def signal(self, sig: signal.Signals) -> set[int]:
        """``sig`` to every process of the node and their groups (not this process's); those found."""
        pids = self.processes()
        for pid in pids:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                group = os.getpgid(pid)
                if group != os.getpgrp():
                    os.killpg(group, sig)
                os.kill(pid, sig)
        return pids

    def kill(self) -> None:
        """The node is lost: every process of it killed at once, as a power cut would."""
        self.signal(signal.SIGKILL)


@dataclass
class LoopbackCluster:
    root: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="srl-ray-")))
    port: int = field(default_factory=free_port)
    nodes: list[LoopbackNode] = field(default_factory=list)
    ports: set[int] = field(default_factory=set)  # every port handed to a node of this cluster
    # Ray's token for this cluster alone: every node is started with it, every client needs it.
    token: str = field(default_factory=lambda: secrets.token_hex(32), repr=False)

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    @property
    def client_env(self) -> dict[str, str]:
        """The environment a Ray client of this cluster needs besides its address (token mode)."""
        return auth_environ(self.token)

    def _start(self, name: str, head: bool, cpus: int, resources: dict[str, float]) -> subprocess.Popen[bytes]:
        node = LoopbackNode(self.root / name, resources)
        self.nodes.append(node)
        ports = free_ports(5, self.ports | {self.port})  # nodes start side by side: none shares one
        self.ports.update(ports)
        command = [
            _ray_cli(),
            "start",
            "--node-ip-address=127.0.0.1",
            "--disable-usage-stats",
            f"--temp-dir={node.temp_dir}",
            f"--num-cpus={cpus}",
            "--object-store-memory=100000000",
            f"--dashboard-agent-listen-port={ports[0]}",
            f"--metrics-export-port={ports[1]}",
            f"--runtime-env-agent-port={ports[2]}",
            f"--dashboard-agent-grpc-port={ports[3]}",
        ]
        if head:
            command += [
                "--head",
                f"--port={self.port}",
                "--include-dashboard=false",
                f"--ray-client-server-port={ports[4]}",
            ]
        else:
            command += [f"--address={self.address}"]
        if resources:
            command.append(f"--resources={json.dumps(resources)}")
        env = {**os.environ, **LOOPBACK_ENV, **self.client_env, NODE_JOBS_DIR: str(node.temp_dir / "jobs")}
        with open(self.root / f"{name}.log", "wb") as log:  # the child holds its own copy
            return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env)

    def start(self, robot_nodes: dict[str, list[str]], cpus: int = 2, timeout: float = 240.0) -> None:
        """The head, then one node per entry (its robots) started side by side; raises if one fails."""
        try:
            self._wait([self._start("head", True, cpus, {})], timeout)
            self.add_nodes(robot_nodes, cpus, timeout)
        except RuntimeError:
            self.stop()
            raise

    def add_nodes(self, robot_nodes: dict[str, list[str]], cpus: int = 1, timeout: float = 240.0) -> list[LoopbackNode]:
        """More nodes (name: its robots), started side by side. Ray gives a node 30 s to register with
        the head, which a busy 2-core machine may miss: a start that fails is removed and tried again
        once, then raises."""
        try:
            return self._add_nodes(robot_nodes, cpus, timeout)
        except RuntimeError:
            return self._add_nodes(robot_nodes, cpus, timeout)

    def _add_nodes(self, robot_nodes: dict[str, list[str]], cpus: int, timeout: float) -> list[LoopbackNode]:
        starting = [
            self._start(name, False, cpus, {f"robot:{robot}": 1.0 for robot in robots})
            for name, robots in robot_nodes.items()
        ]
        added = self.nodes[-len(starting) :] if starting else []
        try:
            self._wait(starting, timeout)
        except RuntimeError:
            for node in added:
                node.kill()
                self.nodes.remove(node)
                shutil.rmtree(node.temp_dir, ignore_errors=True)
            raise
        return added

    def _wait(self, starting: list[subprocess.Popen[bytes]], timeout: float) -> None:
        deadline = time.monotonic() + timeout
        for process in starting:
            code = process.wait(timeout=max(1.0, deadline - time.monotonic()))
            if code != 0:
                logs = "\n".join(p.read_text(errors="replace")[-2000:] for p in self.root.glob("*.log"))
                raise RuntimeError(f"ray start failed (exit code {code}):\n{logs}")

    def stop(self) -> None:
        for node in reversed(self.nodes):
            node.signal(signal.SIGTERM)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(node.processes() for node in self.nodes):
            time.sleep(0.2)
        for node in self.nodes:
            node.kill()
        shutil.rmtree(self.root, ignore_errors=True)
