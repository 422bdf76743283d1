"""A Rerun recording of a scraping run (or of evaluation episodes), from its messages.

The recording goes to an ``.rrd`` file and, at the same time, optionally to a Rerun gRPC server (the
service's, e.g. ``rerun+http://127.0.0.1:9876/proxy``). File and stream are two recording streams
with the same recording id: a missing or slow server never holds up the file.

The live stream is handed to Rerun's gRPC sink only once the server accepts a connection; until
then what the run logs waits in the stream's own buffer (it is forwarded, the static scene first,
when the sink is set), for up to ``live_connect_s``, after which the live stream is given up.
Rerun's sink would wait for the server itself, but it loses the stream when a server comes late
(rerun-sdk 0.41: the 5 s flush that setting a sink does times out, and its stale flush ends the
stream once connected) and blocks the logging thread once its queue of 100 messages is full.

What it holds (entity paths in :mod:`workflows.telemetry.rerun_layout`): the robot as its URDF with
a transform per moving joint and control step, the tool centre point with a trail, the force as an
arrow, the vial with its powder map as vertex colours, the zone the goals are drawn from; ``Fx``,
``Fy``, ``Fz`` and ``|F|`` with the force limit (where the run has one) as a line, the contact
flag, the reward (evaluation episodes), region and pass, progress and powder recovered; state
changes and events as text logs (an event at its kind's severity).
Timelines: ``step`` (control steps) and ``sim_time`` (simulated seconds).

.. warning:: Telemetry frames are written in columns, one batch per wake-up of the worker thread,
   because the run steps at several hundred control steps per second and a ``log`` call per entity
   and frame would take a good part of the interpreter from it.

Killed at any moment, the file is readable up to the last flush (every ``flush_every_s``): an
``.rrd`` is a stream of self-contained messages; only the footer (an index) is missing, which
``rerun rrd optimize`` can add afterwards.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
import uuid
from collections import deque
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlsplit

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from workflows.messages import (
    EventMessage,
    Message,
    PowderMessage,
    ProgressMessage,
    ResultMessage,
    Severity,
    StateMessage,
    TelemetryMessage,
)
from workflows.telemetry import rerun_layout as paths
from workflows.telemetry.consumer import BackgroundConsumer
from workflows.telemetry.scene import (
    ARM_JOINT_NAMES,
    FINGER_JOINT_NAMES,
    GLASS_RGBA,
    ROBOT_BASE,
    ScrapeScene,
    VialTracker,
    powder_colours,
)

logger = logging.getLogger(__name__)

APPLICATION_ID = "scrapelab"
FORCE_ARROW_M_PER_N = 0.002  # 10 N draws as a 2 cm arrow
POWDER_LINE = (236, 168, 52)
TRAIL_EVERY = 5  # control steps between two trail strips
_LEVEL = {
    Severity.info: rr.TextLogLevel.INFO,
    Severity.warning: rr.TextLogLevel.WARN,
    Severity.error: rr.TextLogLevel.ERROR,
}
_FORCE_COLOURS = [(230, 80, 80), (80, 180, 80), (70, 120, 230), (40, 40, 40), (200, 0, 0)]
_WARN_STATES = frozenset({"needs_attention", "aborted"})
RERUN_GRPC_PORT = 9876  # a gRPC URL's port when it names none
LiveState = Literal["off", "connecting", "connected", "sent", "gave up", "failed"]
_ERROR_STATES = frozenset({"failed"})


class RerunRecorder(BackgroundConsumer):
    """Consumes a run's messages (state, event, progress, telemetry, powder, result; the others are
    ignored) through the non-blocking :meth:`sink`; writes them to ``path`` and, with ``grpc_url``,
    streams them to a Rerun gRPC server.

    Telemetry frames may carry ``reward`` (evaluation episodes do). Call :meth:`close`
    at the end: it writes what is queued and finalises the file (with its footer).

    ``batch_interval_s``: frames are written at most this often, so a live viewer lags by about
    that much (plus Rerun's own 0.2 s batching); larger batches cost the run less (about 30-60 us
    of the interpreter per frame at 0.5 s, measured on this machine). ``flush_every_s``: how much a
    killed run can lose at most, besides what was still queued. ``live_connect_s``: how long the
    live stream waits for its server to accept a connection (what is logged meanwhile is kept in
    memory and sent when it does); :attr:`live_state` says where it is.
    """

    def __init__(
        self,
        path: str | Path | None,
        *,
        scene: ScrapeScene | None = None,
        grpc_url: str | None = None,
        recording_id: str | None = None,
        name: str | None = None,
        trail_length: int = 60,
        flush_every_s: float = 1.0,
        batch_interval_s: float = 0.5,
        max_queue: int = 10_000,
        live_connect_s: float = 60.0,
        start: bool = True,
    ) -> None:
        if path is None and grpc_url is None:
            raise ValueError("RerunRecorder needs a file path, a grpc_url, or both")
        super().__init__(
            name="rerun-recorder", max_queue=max_queue, tick_s=flush_every_s, batch_interval_s=batch_interval_s
        )
        self.path = Path(path) if path is not None else None
        self.grpc_url = grpc_url
        self.scene = scene or ScrapeScene()
        self.recording_id = recording_id or uuid.uuid4().hex
        self.frames_written = 0
        self.frames_flushed = 0  # frames in the file for sure: what a run killed now would keep
        self._name = name
        self._trail: deque[np.ndarray] = deque(maxlen=trail_length)
        self._trail_length = trail_length
        self._fingers: list[Any] = []
        self._vial = VialTracker()
        self._step = 0
        self._control_period = 0.04  # s per step until frames tell (sim_time / step)
        self._streams: list[rr.RecordingStream] = []
        self._live_threads: list[threading.Thread] = []  # the gRPC stream's connect and close
        self._live_connect_s = live_connect_s
        self.live_state: LiveState = "off" if grpc_url is None else "connecting"
        self._file_stream: rr.RecordingStream | None = None
        self._joints: list[Any] = []
        self._fingers_logged = False
        self._open_streams()
        if start:
            self.start()

    # -- set-up -----------------------------------------------------------------------------------
    def _open_streams(self) -> None:
        blueprint = paths.default_blueprint()
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file_stream = self._new_stream()
            self._file_stream.set_sinks(rr.FileSink(self.path), default_blueprint=blueprint)
        if self.grpc_url is not None:
            # On a thread of its own, while what is logged meanwhile waits in the stream's buffer.
            self._live_thread(self._connect_live, self._new_stream(), self.grpc_url, blueprint)
        tree = rr.urdf.UrdfTree.from_file_path(self.scene.urdf, entity_path_prefix="world")
        by_name = {joint.name: joint for joint in tree.joints()}
        self._joints = [by_name[name] for name in ARM_JOINT_NAMES]
        self._fingers = [by_name[name] for name in FINGER_JOINT_NAMES if name in by_name]
        for stream in self._streams:
            tree.log_urdf_to_recording(stream)
        self._log_static()

    def _new_stream(self) -> rr.RecordingStream:
        stream = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)
        if self._name:
            stream.send_recording_name(self._name)
        self._streams.append(stream)
        return stream

    def _log_static(self) -> None:
        scene = self.scene
        self._log(paths.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._log(
            paths.ROBOT_BASE,
            rr.Transform3D(translation=ROBOT_BASE, parent_frame=f"tf#{paths.WORLD}", child_frame="panda_link0"),
            static=True,
        )
        vertices, faces = scene.glass_mesh()
        self._log(
            paths.GLASS,
            rr.Mesh3D(vertex_positions=vertices, triangle_indices=faces, albedo_factor=GLASS_RGBA),
            static=True,
        )
        vertices, faces = scene.powder_mesh()
        self._log(paths.POWDER, rr.Mesh3D(vertex_positions=vertices, triangle_indices=faces), static=True)
        centre, half = scene.goal_zone()
        self._log(
            paths.GOAL_ZONE,
            rr.Boxes3D(centers=[centre], half_sizes=[half], colors=[(60, 200, 90, 120)], labels=["goal zone"]),
            static=True,
        )
        self._log(paths.TCP, rr.TransformAxes3D(0.015), static=True)
        names, colors, widths = list(paths.FORCE_SERIES), _FORCE_COLOURS[:4], [1.0, 1.0, 1.0, 1.5]
        if scene.force_limit_n is not None:
            names.append(f"|Fz| limit ({scene.force_limit_n:.0f} N)")
            colors, widths = _FORCE_COLOURS, [*widths, 2.0]
        self._log(paths.FORCE, rr.SeriesLines(names=names, colors=colors, widths=widths), static=True)
        self._log(paths.CONTACT, rr.SeriesLines(names="contact", colors=(150, 90, 200)), static=True)
        self._log(paths.REWARD, rr.SeriesLines(names="reward", colors=(20, 140, 140)), static=True)
        self._log(paths.PROGRESS, rr.SeriesLines(names="progress", colors=(90, 90, 90)), static=True)
        self._log(paths.POWDER_RECOVERED, rr.SeriesLines(names="powder recovered", colors=POWDER_LINE), static=True)
        self._log(paths.REGION_PASS, rr.SeriesLines(names=["region (from 0)", "pass (from 0)"]), static=True)
        # The vial and its powder at the start, before any message.
        self._set_time(0, 0.0)
        self._log_vial()
        self._log(paths.POWDER, rr.Mesh3D.from_fields(vertex_colors=_vertex_colours(scene.initial_powder())))

    # -- writing ----------------------------------------------------------------------------------
    def _log(self, entity: str, *archetypes: Any, static: bool = False) -> None:
        for stream in self._streams:
            stream.log(entity, *archetypes, static=static)

    def _send(self, entity: str, indexes: list[rr.TimeColumn], columns: Any) -> None:
        for stream in self._streams:
            stream.send_columns(entity, indexes=indexes, columns=columns)

    def _set_time(self, step: int, sim_time: float) -> None:
        for stream in self._streams:
            stream.set_time(paths.STEP, sequence=step)
            stream.set_time(paths.SIM_TIME, duration=sim_time)

    def _log_vial(self) -> None:
        self._log(
            paths.VIAL,
            rr.Transform3D(
                translation=self.scene.vial_origin,
                quaternion=rr.Quaternion(xyzw=self.scene.vial_quaternion_xyzw(self._vial.rotation)),
            ),
        )

    def handle(self, batch: list[Message]) -> None:
        # All frames of the batch in one set of columns; the other messages after them, each at the
        # step it came at (the last frame before it): the timelines order them, not the calls.
        frames: list[TelemetryMessage] = []
        others: list[tuple[int, Message]] = []
        step = self._step
        for msg in batch:
            if isinstance(msg, TelemetryMessage):
                frames.append(msg)
                step = msg.step
            else:
                others.append((step, msg))
        if frames:
            self._write_frames(frames)
        for at, msg in others:
            self._write_message(msg, at)

    def _write_frames(self, frames: list[TelemetryMessage]) -> None:
        steps = np.array([f.step for f in frames], dtype=np.int64)
        sim_time = np.array([f.sim_time for f in frames])
        indexes = [rr.TimeColumn(paths.STEP, sequence=steps), rr.TimeColumn(paths.SIM_TIME, duration=sim_time)]
        joints = np.array([f.joints for f in frames], dtype=np.float64)
        tcp = np.array([f.tcp for f in frames], dtype=np.float64)
        quaternion = np.array([f.tcp_orientation for f in frames], dtype=np.float64)
        force = np.array([f.force for f in frames], dtype=np.float64)
        if not self._fingers_logged:
            # The fingers stay closed on the handle: set once, at the first frame.
            self._set_time(int(steps[0]), float(sim_time[0]))
            for finger in self._fingers:
                self._log(f"{paths.JOINTS}/{finger.name}", finger.compute_transform(self.scene.finger_opening))
            self._fingers_logged = True
        for i, joint in enumerate(self._joints):
            columns = joint.compute_transform_columns(joints[:, i], clamp=False)
            self._send(f"{paths.JOINTS}/{joint.name}", indexes, columns)
        self._send(paths.TCP, indexes, rr.Transform3D.columns(translation=tcp, quaternion=quaternion))
        self._write_trail(steps, sim_time, tcp)
        self._send(
            paths.FORCE_ARROW,
            indexes,
            rr.Arrows3D.columns(origins=tcp, vectors=force * FORCE_ARROW_M_PER_N),
        )
        series = np.hstack([force, np.linalg.norm(force, axis=1, keepdims=True)])
        if self.scene.force_limit_n is not None:
            series = np.hstack([series, np.full((len(frames), 1), self.scene.force_limit_n)])
        self._send(paths.FORCE, indexes, rr.Scalars.columns(scalars=series))
        contact = np.array([float(f.contact) for f in frames])
        self._send(paths.CONTACT, indexes, rr.Scalars.columns(scalars=contact))
        position = np.array([(f.region or 0, f.pass_index or 0) for f in frames], dtype=np.float64)
        self._send(paths.REGION_PASS, indexes, rr.Scalars.columns(scalars=position))
        self._write_optional(frames, steps, sim_time)
        rotated = [f for f in frames if self._vial.update(f)]
        if rotated:
            self._set_time(rotated[-1].step, rotated[-1].sim_time)
            self._log_vial()
        self._step = int(steps[-1])
        if steps[-1] > 0:
            self._control_period = float(sim_time[-1]) / int(steps[-1])
        self.frames_written += len(frames)

    def _write_optional(self, frames: list[TelemetryMessage], steps: np.ndarray, sim_time: np.ndarray) -> None:
        """The reward (evaluation episodes' frames carry it) and the goal (where a frame has one)."""
        rewards = np.array([f.reward is not None for f in frames])
        if rewards.any():
            values = np.array([f.reward for f in frames if f.reward is not None], dtype=np.float64)
            self._send(paths.REWARD, _indexes(steps[rewards], sim_time[rewards]), rr.Scalars.columns(scalars=values))
        goals = np.array([len(f.goal) == 3 for f in frames])
        if goals.any():
            points = np.array([f.goal for f in frames if len(f.goal) == 3], dtype=np.float64)
            self._send(paths.GOAL, _indexes(steps[goals], sim_time[goals]), rr.Points3D.columns(positions=points))

    def _write_trail(self, steps: np.ndarray, sim_time: np.ndarray, tcp: np.ndarray) -> None:
        """Every ``TRAIL_EVERY`` steps, the TCP's last ``trail_length`` positions up to that step (a
        strip per row is the costliest column to build; a fifth of a second simulated is smooth)."""
        history = np.array(self._trail).reshape(-1, 3)
        points = np.vstack([history, tcp])
        offset = len(history)
        rows = np.nonzero(steps % TRAIL_EVERY == 0)[0]
        self._trail.extend(tcp)
        if rows.size == 0:
            return
        strips = [points[max(0, offset + i + 1 - self._trail_length) : offset + i + 1] for i in rows]
        self._send(paths.TCP_TRAIL, _indexes(steps[rows], sim_time[rows]), rr.LineStrips3D.columns(strips=strips))

    def _write_message(self, msg: Message, step: int) -> None:
        sim_time = msg.sim_time if isinstance(msg, EventMessage) and msg.sim_time is not None else None
        self._set_time(step, step * self._control_period if sim_time is None else sim_time)
        if isinstance(msg, StateMessage):
            text = f"{msg.state}: {msg.reason}" if msg.reason else msg.state
            self._log(paths.STATE_LOG, rr.TextLog(text, level=_state_level(msg.state)))
        elif isinstance(msg, EventMessage):
            self._log(paths.EVENT_LOG, rr.TextLog(f"{msg.kind.value}: {msg.message}", level=_LEVEL[msg.severity]))
            if self._vial.update(msg):
                self._log_vial()
        elif isinstance(msg, ProgressMessage) and msg.regions is not None:  # a scraping run's (or episodes')
            passes = msg.passes or 1
            done = ((msg.region or 0) * passes + (msg.pass_index or 0)) / max(msg.regions * passes, 1)
            self._log(paths.PROGRESS, rr.Scalars(done))
            if msg.powder_recovered is not None:
                self._log(paths.POWDER_RECOVERED, rr.Scalars(msg.powder_recovered))
        elif isinstance(msg, PowderMessage):
            self._log(paths.POWDER, rr.Mesh3D.from_fields(vertex_colors=_vertex_colours(msg.cells)))
        elif isinstance(msg, ResultMessage):
            self._log(paths.STATE_LOG, rr.TextLog(_result_text(msg), level=_state_level(msg.state)))

    # -- flushing ---------------------------------------------------------------------------------
    def tick(self) -> None:
        if self._file_stream is not None:
            written = self.frames_written
            self._file_stream.flush(timeout_sec=5.0)
            self.frames_flushed = written

    def _finish(self) -> None:
        # The file first, complete with its footer; a gRPC stream then finishes on its own thread: a
        # server that went away costs its 5 s connection wait there, not the caller of close().
        for stream in self._streams:
            if stream is self._file_stream:
                stream.flush(timeout_sec=5.0)
                stream.disconnect()
            else:
                self._live_thread(self._close_live, stream)
        logger.info("rerun recording %s: %d frames, %d dropped", self.path, self.frames_written, self.dropped_total)

    def _connect_live(self, stream: rr.RecordingStream, url: str, blueprint: rrb.Blueprint) -> None:
        address = urlsplit(url)
        host, port = address.hostname or "127.0.0.1", address.port or RERUN_GRPC_PORT
        deadline = time.monotonic() + self._live_connect_s
        while True:
            try:
                with socket.create_connection((host, port), timeout=1.0):
                    break
            except OSError as err:
                if time.monotonic() >= deadline:
                    self._drop_live(stream)
                    self.live_state = "gave up"
                    logger.warning(
                        "rerun live stream: %s did not accept a connection within %.0f s (%s); "
                        "only the file records this run",
                        url,
                        self._live_connect_s,
                        err,
                    )
                    return
                time.sleep(0.2)
        stream.set_sinks(rr.GrpcSink(url), default_blueprint=blueprint)  # what waited goes first
        self.live_state = "connected"

    def _close_live(self, stream: rr.RecordingStream) -> None:
        if self.live_state != "connected":
            return
        try:
            stream.flush(timeout_sec=60.0)
        except Exception as err:  # a server that went away mid-run: the file has it all
            self.live_state = "failed"
            logger.warning("rerun live stream to %s: not all sent (%s)", self.grpc_url, err)
        else:
            self.live_state = "sent"
        stream.disconnect()

    def _drop_live(self, stream: rr.RecordingStream) -> None:
        # A new list, not a removal: the worker thread may be looping over the old one right now.
        self._streams = [kept for kept in self._streams if kept is not stream]

    def _live_thread(self, target: Any, *args: Any, **kwargs: Any) -> None:
        # After the connect, in order: a close that starts before the connect ended waits for it.
        before = list(self._live_threads)

        def run() -> None:
            for thread in before:
                thread.join()
            target(*args, **kwargs)

        thread = threading.Thread(target=run, name="rerun-grpc", daemon=True)
        self._live_threads.append(thread)
        thread.start()

    def wait_for_live(self, timeout_s: float) -> bool:
        """After :meth:`close`: wait until the live (gRPC) stream has sent what it held and closed
        (or was given up), at most ``timeout_s``; False if it is still connecting or sending."""
        deadline = time.monotonic() + timeout_s
        for thread in self._live_threads:
            thread.join(max(deadline - time.monotonic(), 0.0))
        return not any(thread.is_alive() for thread in self._live_threads)


def _indexes(steps: np.ndarray, sim_time: np.ndarray) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(paths.STEP, sequence=steps), rr.TimeColumn(paths.SIM_TIME, duration=sim_time)]


def _state_level(state: str) -> rr.TextLogLevel:
    if state in _ERROR_STATES:
        return rr.TextLogLevel.ERROR
    return rr.TextLogLevel.WARN if state in _WARN_STATES else rr.TextLogLevel.INFO


def _result_text(msg: ResultMessage) -> str:
    text = f"result: {msg.state}" + (f" ({msg.reason})" if msg.reason else "")
    summary = msg.summary or {}
    if "powder_recovered" in summary:
        text += f", powder recovered {summary['powder_recovered']}"
    if "passes_done" in summary:
        text += f", passes {summary.get('passes_reached_goal')}/{summary['passes_done']} reached the goal"
    return text


def _vertex_colours(cells: Any) -> np.ndarray:
    """Each cell's colour on its quad's four vertices."""
    return np.repeat(powder_colours(cells), 4, axis=0)
