"""A real franky-sim scraping rig (``scrapelab franka-sim``) on a loopback address of its own."""

from __future__ import annotations

import random
import socket
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

pytest.importorskip(
    "franky", reason="franky (the Franka driver's bindings) is not installed: pip install -e '.[franka]'"
)
pytest.importorskip(
    "franky_sim", reason="franky-sim (the Franka simulator) is not installed: pip install -e '.[franka]'"
)

from workflows.robots.franka.launch import spawn_rig, stop_rig


@dataclass
class Rig:
    process: subprocess.Popen[str]
    host: str
    side_port: int

    def entry(self, **config: Any) -> dict[str, Any]:
        """The robot entry the service would give a worker for this rig."""
        base = {
            "realtime": "ignore",
            "tool_mount": "flange",
            "gripper": False,
            "side_channel": f"{self.host}:{self.side_port}",
        }
        return {"name": "rig", "kind": "franka", "address": self.host, "port": 1337, "config": {**base, **config}}


def _free_port(host: str) -> int:
    with socket.socket() as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def start_rig() -> Rig:
    # A loopback address of its own: libfranka's ports (1337, 1338) are fixed, other tests' rigs may run.
    host = f"127.{random.randint(64, 250)}.{random.randint(1, 250)}.{random.randint(1, 250)}"
    port = _free_port(host)
    return Rig(spawn_rig(host, port), host, port)


def _stop(rig: Rig) -> None:
    stop_rig(rig.process)


@pytest.fixture(scope="session")
def rig() -> Iterator[Rig]:
    started = start_rig()
    yield started
    _stop(started)


@pytest.fixture
def own_rig() -> Iterator[Rig]:
    """A rig for one test (one that kills it)."""
    started = start_rig()
    yield started
    _stop(started)


def start_gripper_rig() -> Rig:
    """A rig whose scraper stands in its holder, for the Franka Hand to take (``--tool gripper``)."""
    host = f"127.{random.randint(64, 250)}.{random.randint(1, 250)}.{random.randint(1, 250)}"
    port = _free_port(host)
    return Rig(spawn_rig(host, port, ["--tool", "gripper"]), host, port)
