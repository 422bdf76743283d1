"""The viser view: it answers over HTTP, its scene follows a run, several browsers watch, replay."""

import json
import math
import threading
import time
import urllib.request

import msgspec
import numpy as np
import pytest
import viser
import websockets.sync.client
import zstandard
from websockets.exceptions import ConnectionClosed

from server.telemetry import free_port
from tests.telemetry.conftest import frames, tiny_params, tiny_scene
from workflows.messages import Message, PowderMessage, to_wire
from workflows.protocols import fan_out
from workflows.scraping.runner import run_scrape
from workflows.telemetry import ViserReplay, ViserView, load_messages
from workflows.telemetry.scene import powder_colours

CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": (1.0, 0.0, 0.0, 0.0),
    "position": (0.4, -0.4, 0.3),
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 480,
    "image_width": 640,
    "look_at": (0.0, 0.0, 0.04),
    "up_direction": (0.0, 0.0, 1.0),
}


class ViserClient:
    """A browser's end of viser's websocket: it reports its camera, as the web client does on
    connecting (viser counts it as a client from then on), and decodes what the server sends
    (viser 1.1's wire format: two little-endian sizes, zstd-compressed msgpack, raw buffers)."""

    def __init__(self, port: int, read: bool = True) -> None:
        self.socket = websockets.sync.client.connect(
            f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None
        )
        self.socket.send(msgspec.msgpack.encode(CAMERA))
        self.messages: list[dict] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        if read:
            self._reader.start()

    def _read(self) -> None:
        decompress = zstandard.ZstdDecompressor().decompress
        try:
            for raw in self.socket:
                compressed = int.from_bytes(raw[8:16], "little")
                self.messages.extend(msgspec.msgpack.decode(decompress(raw[16 : 16 + compressed]))["messages"])
        except ConnectionClosed:
            pass

    def last(self, msg_type: str, name: str) -> dict | None:
        return next((m for m in reversed(self.messages) if m["type"] == msg_type and m.get("name") == name), None)

    def close(self) -> None:
        self.socket.close()


def wait_for(condition, what: str, timeout: float = 20.0) -> None:
    """Poll until ``condition()``; the deadline only bounds a hang, nothing is timed."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"gave up waiting for {what}"
        time.sleep(0.05)


def joint4_wxyz(angle: float) -> list[float]:
    """panda_joint4's frame: origin rotated by pi/2 about x, then the joint's turn about its z axis."""
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    h = angle / 2
    return [c * math.cos(h), s * math.cos(h), -s * math.sin(h), c * math.sin(h)]


@pytest.fixture
def view():
    view = ViserView(tiny_scene(), port=free_port(), stop_server_on_close=False)
    yield view
    view.close()
    view.server.stop()


def test_the_view_answers_over_http(view):
    with urllib.request.urlopen(view.url, timeout=10) as response:
        assert response.status == 200
        assert b"<html" in response.read().lower()


def test_two_browsers_watch_a_run_and_the_scene_follows_its_frames(view):
    browsers = [ViserClient(view.port), ViserClient(view.port)]
    wait_for(lambda: len(view.server.get_clients()) == 2, "two connected browsers")
    messages: list[Message] = []  # what the view was sent
    summary = run_scrape(tiny_params(), telemetry=fan_out([view.sink, messages.append]))
    view.close()  # handles what is queued and draws the last frame (the server keeps serving)

    last = frames(messages)[-1]
    assert summary["state"] == "succeeded" and view.dropped_total == 0
    shown = view.drawing.shown
    assert shown is not None and shown.step == last.step == summary["control_steps"]
    # Server side: the arm's joint frame, the powder, the goal are those of the run's last messages.
    joint4 = view.drawing._arm_joints.frames[3]
    assert list(joint4.wxyz) == pytest.approx(joint4_wxyz(last.joints[3]), abs=1e-6)
    last_powder = [m for m in messages if isinstance(m, PowderMessage)][-1].cells
    assert np.array_equal(view.drawing.powder.colors, powder_colours(last_powder))
    assert list(view.drawing.goal.position) == pytest.approx(last.goal, abs=1e-6)
    # Browser side: both were sent the same last pose of that joint.
    for browser in browsers:
        wait_for(
            lambda b=browser: (
                (m := b.last("SetOrientationMessage", joint4.name)) is not None
                and list(m["wxyz"]) == pytest.approx(list(joint4.wxyz), abs=1e-6)
            ),
            "the last joint pose at the browser",
        )
        assert browser.last("PointCloudMessage", "/vial/powder") is not None  # the scene, from its start
    for browser in browsers:
        browser.close()


def test_a_browser_that_stops_reading_does_not_hold_up_the_run(view):
    stalled = ViserClient(view.port, read=False)
    wait_for(lambda: len(view.server.get_clients()) == 1, "the browser connected")
    summary = run_scrape(tiny_params(), telemetry=view.sink)
    view.close()
    assert summary["state"] == "succeeded" and view.drawing.shown.step == summary["control_steps"]
    stalled.close()


def test_a_replay_shows_the_recorded_run_at_the_slider_s_frame(tmp_path, run_messages):
    # As a job directory keeps them: JSON lines, the last one cut short by a kill.
    path = tmp_path / "messages.jsonl"
    text = "".join(json.dumps(to_wire(m)) + "\n" for m in run_messages)
    path.write_text(text + '{"v": 2, "type": "telem')
    messages = load_messages(path)
    assert messages == run_messages

    recorded = frames(messages)
    replay = ViserReplay(messages, tiny_scene(), port=free_port())
    try:
        assert replay.drawing.shown.step == recorded[0].step
        browser = ViserClient(replay.port)
        replay.slider.value = 30
        wait_for(lambda: replay.drawing.shown.step == recorded[30].step, "frame 30 shown")
        joint4 = replay.drawing._arm_joints.frames[3]
        assert list(joint4.wxyz) == pytest.approx(joint4_wxyz(recorded[30].joints[3]), abs=1e-6)
        assert replay.drawing.shown.trail[-1] == pytest.approx(recorded[30].tcp)
        replay.speed.value = 20.0
        replay.playing.value = True
        wait_for(lambda: replay.drawing.shown.step == recorded[-1].step, "played to the end")
        wait_for(lambda: not replay.playing.value, "play stops at the end")
        wait_for(lambda: browser.last("SetOrientationMessage", joint4.name) is not None, "the browser follows")
        browser.close()
    finally:
        replay.close()
