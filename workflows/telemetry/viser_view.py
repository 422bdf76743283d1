"""A viser 3D view of a scraping run in the browser: live from its messages, or replayed with a slider.

Live: :class:`ViserView` takes a run's messages through the non-blocking ``sink`` (the worker folds
them into the latest frame and redraws at most ``max_fps`` times a second: a browser needs no
more, and the run keeps its interpreter). Replay: :class:`ViserReplay` shows recorded messages (a
job's ``messages.jsonl``, :func:`workflows.telemetry.load_messages`) with a time slider and a play
button. Several browsers can watch either at once.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import threading
import time
from collections.abc import Sequence
from typing import TextIO

import viser

from workflows.messages import Message
from workflows.telemetry.consumer import BackgroundConsumer
from workflows.telemetry.scene import ScrapeScene
from workflows.telemetry.trajectory import LiveState, Trajectory
from workflows.telemetry.viser_scene import ViserScene

logger = logging.getLogger(__name__)


def _to_stderr() -> contextlib.redirect_stdout[TextIO]:
    """viser prints its banner and "Server stopped" on stdout, where a worker speaks the protocol."""
    return contextlib.redirect_stdout(sys.stderr)


def _server(host: str, port: int) -> viser.ViserServer:
    with _to_stderr():
        server = viser.ViserServer(host=host, port=port, verbose=False)
    logger.info("viser view at http://%s:%d", host, server.get_port())
    return server


def _stop(server: viser.ViserServer) -> None:
    with _to_stderr():
        server.stop()


class _Served:
    """Where browsers connect to a view's viser server."""

    server: viser.ViserServer
    host: str

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"


class ViserView(BackgroundConsumer, _Served):
    """Live view: ``sink(msg)`` queues a run's messages; browsers at :attr:`url` follow the run."""

    def __init__(
        self,
        scene: ScrapeScene | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        max_fps: float = 15.0,
        trail_length: int = 120,
        max_queue: int = 10_000,
        stop_server_on_close: bool = True,
        start: bool = True,
    ) -> None:
        super().__init__(name="viser-view", max_queue=max_queue, tick_s=1.0 / max_fps, batch_interval_s=1.0 / max_fps)
        self.scene = scene or ScrapeScene()
        self.server = _server(host, port)
        self.host = host
        self.drawing = ViserScene(self.server, self.scene)
        self.state = LiveState(self.scene, trail_length=trail_length)
        self.frames_shown = 0
        self._min_interval = 1.0 / max_fps
        self._last_show = 0.0
        self._dirty = False
        self._stop_server = stop_server_on_close
        if start:
            self.start()

    def handle(self, batch: list[Message]) -> None:
        for msg in batch:
            self._dirty |= self.state.update(msg)
        if self._dirty and time.monotonic() - self._last_show >= self._min_interval:
            self._show()

    def tick(self) -> None:
        if self._dirty:
            self._show()

    def _show(self) -> None:
        frame = self.state.frame
        if frame is not None:
            self.drawing.show(frame)
            self.frames_shown += 1
        self._dirty = False
        self._last_show = time.monotonic()

    def _finish(self) -> None:
        if self._stop_server:
            _stop(self.server)


class ViserReplay(_Served):
    """Replay of recorded messages: a slider over the telemetry frames and a play button."""

    def __init__(
        self,
        messages: Sequence[Message],
        scene: ScrapeScene | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        trail_length: int = 120,
        fps: float = 25.0,
    ) -> None:
        self.scene = scene or ScrapeScene()
        self.trajectory = Trajectory(self.scene, messages, trail_length=trail_length)
        self.server = _server(host, port)
        self.host = host
        self.drawing = ViserScene(self.server, self.scene)
        last = len(self.trajectory) - 1
        gui = self.server.gui
        self.slider = gui.add_slider("frame", min=0, max=max(last, 1), step=1, initial_value=0)
        self.playing = gui.add_checkbox("play", initial_value=False)
        self.speed = gui.add_slider("speed (x real time)", min=0.25, max=20.0, step=0.25, initial_value=1.0)
        self.slider.on_update(lambda _event: self.show(int(self.slider.value)))
        self._fps = fps
        self._stop = threading.Event()
        self._player = threading.Thread(target=self._play, name="viser-replay", daemon=True)
        self.show(0)
        self._player.start()

    def show(self, index: int) -> None:
        self.drawing.show(self.trajectory.frame(index))

    def _play(self) -> None:
        # Advances the slider (which redraws) at the recording's simulated pace times the speed.
        control_period = float(self.trajectory.sim_time[-1] / max(self.trajectory.steps[-1], 1)) or 0.04
        while not self._stop.wait(1.0 / self._fps):
            if not self.playing.value:
                continue
            frames = max(1, round(float(self.speed.value) / (self._fps * control_period)))
            index = int(self.slider.value) + frames
            if index >= len(self.trajectory):
                index = len(self.trajectory) - 1
                self.playing.value = False  # type: ignore[misc]  # viser has a setter; mypy misses it
            self.slider.value = index  # type: ignore[misc]

    def close(self) -> None:
        self._stop.set()
        self._player.join(timeout=2.0)
        _stop(self.server)
