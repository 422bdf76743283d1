"""Start a franky-sim scraping rig (``scrapelab franka-sim``) as a child process, for tests and
benchmarks: it returns once the rig listens (libfranka's ports and the side channel)."""

from __future__ import annotations

import json
import random
import socket
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


def spawn_rig(host: str, side_port: int, extra: Sequence[str] = ()) -> subprocess.Popen[str]:
    """The rig's process, listening; raises RuntimeError when it exits before saying it is ready."""
    process = subprocess.Popen(
        [sys.executable, "-m", "scrapelab.cli", "franka-sim", "--host", host, "--side-port", str(side_port), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    assert process.stdout is not None
    line = process.stdout.readline()  # the rig's one line, once both servers listen
    if not line or not json.loads(line).get("ready"):
        process.kill()
        code = process.wait(30)
        raise RuntimeError(f"the franky-sim rig did not start (exit code {code}): run it by hand to see why")
    return process


def stop_rig(process: subprocess.Popen[str], timeout_s: float = 10.0) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout_s)


@dataclass
class LoopbackRig:
    """A rig process on a loopback address of its own (libfranka's ports, 1337 and 1338, are fixed:
    each rig needs its own address, so several may run at once)."""

    process: subprocess.Popen[str]
    host: str
    side_port: int

    def entry(self, **config: Any) -> dict[str, Any]:
        """The robot entry the service would give a worker for this rig (``config`` over its defaults)."""
        base = {
            "realtime": "ignore",
            "tool_mount": "flange",
            "gripper": False,
            "side_channel": f"{self.host}:{self.side_port}",
        }
        return {"name": "rig", "kind": "franka", "address": self.host, "port": 1337, "config": {**base, **config}}


def start_loopback_rig(extra: Sequence[str] = ()) -> LoopbackRig:
    """A rig on a random 127.x.y.z address, its side channel on a free port there."""
    host = f"127.{random.randint(64, 250)}.{random.randint(1, 250)}.{random.randint(1, 250)}"
    with socket.socket() as sock:
        sock.bind((host, 0))
        port = int(sock.getsockname()[1])
    return LoopbackRig(spawn_rig(host, port, extra), host, port)
