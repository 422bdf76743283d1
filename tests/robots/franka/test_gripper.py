"""The gripper path on a real franky-sim rig: the Franka Hand takes the scraper from its holder
(franky.Gripper over franky-sim's gripper protocol), scrapes one region, and puts it back."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from tests.robots.franka.conftest import Rig, start_gripper_rig
from tests.robots.franka.test_franka_robot import run_in_thread
from workflows.envs.config import ScraperSpec, VialSpec
from workflows.robots.franka.channel import RigChannel
from workflows.robots.franka.launch import stop_rig
from workflows.robots.franka.rig import HAND_TCP, RigSpec
from workflows.scraping import runner
from workflows.scraping.params import ScrapeParams

HOLDER = RigSpec().holder_position


@pytest.fixture
def gripper_rig() -> Iterator[Rig]:
    started = start_gripper_rig()
    yield started
    stop_rig(started.process)


class ToolWatcher:
    """Samples the rig's ``tool`` reply on its own side-channel connection while a run goes on."""

    def __init__(self, rig: Rig) -> None:
        self.channel = RigChannel(rig.host, rig.side_port)
        self.samples: list[dict[str, Any]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True)

    def _watch(self) -> None:
        while not self._stop.is_set():
            self.samples.append(self.channel.request("tool"))
            time.sleep(0.05)

    def __enter__(self) -> ToolWatcher:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(5)
        self.channel.close()


def _in_vial(tip: list[float]) -> bool:
    vial, centre = VialSpec(), RigSpec().vial_floor_centre
    radial = math.hypot(tip[0] - centre[0], tip[1] - centre[1])
    return radial < vial.inner_radius and centre[2] - 0.002 < tip[2] < centre[2] + vial.height


def test_the_hand_takes_the_scraper_scrapes_and_returns_it(gripper_rig: Rig) -> None:
    channel = RigChannel(gripper_rig.host, gripper_rig.side_port)
    start = channel.request("tool")
    assert not start["held"]
    assert np.linalg.norm(np.subtract(start["tip"], HOLDER)) < 0.003  # standing in its holder

    params = ScrapeParams(policy="scripted", regions=24, passes=1, only_regions=[0], robot="rig")
    entry = gripper_rig.entry(tool_mount="gripper", gripper=True, holder_pose={"position": list(HOLDER)})
    with ToolWatcher(gripper_rig) as watcher:
        summary = run_in_thread(lambda: runner.run_scrape(params, robot_entry=entry))
    assert summary["state"] == "succeeded", summary["reason"]
    assert summary["passes_done"] == 1 and summary["regions_scraped"] == [0]
    assert summary["powder_recovered"] is not None

    # During the pass the scraper was in the hand: welded by the closed fingers, its frame at the
    # hand's (its origin HAND_TCP behind the TCP), the blade tip inside the vial.
    in_vial = [s for s in watcher.samples if _in_vial(s["tip"])]
    assert in_vial, "the blade tip never entered the vial"
    length = ScraperSpec().length
    for sample in in_vial:
        assert sample["held"] and abs(sample["width"] - 2 * ScraperSpec().handle_radius) < 0.002
        offset = np.linalg.norm(np.subtract(sample["position"], sample["tcp"]))
        assert abs(offset - HAND_TCP) < 0.005
        assert abs(np.linalg.norm(np.subtract(sample["tip"], sample["tcp"])) - length) < 0.005

    # Back in its holder, let go of, the hand away (the simulator may run slower than real time on a
    # busy machine: the scraper is given up to 10 s of wall clock to settle).
    deadline = time.monotonic() + 10.0
    end = channel.request("tool")
    while time.monotonic() < deadline and (end["held"] or np.linalg.norm(np.subtract(end["tip"], HOLDER)) >= 0.004):
        time.sleep(0.2)
        end = channel.request("tool")
    channel.close()
    assert not end["held"]
    assert np.linalg.norm(np.subtract(end["tip"], HOLDER)) < 0.004
    axis = np.subtract(end["position"], end["tip"])  # upright: the bores' 2 mm clearances allow ~3 degrees
    assert math.degrees(math.acos(axis[2] / np.linalg.norm(axis))) < 3.5
    assert np.linalg.norm(np.subtract(end["tcp"], end["tip"])) > 0.05
