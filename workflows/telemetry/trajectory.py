"""A run's messages folded into what a 3D view shows: the latest frame live, every frame for replay."""

from __future__ import annotations

import bisect
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from workflows.messages import Message, PowderMessage, StateMessage, TelemetryMessage
from workflows.telemetry.scene import ScrapeScene, VialTracker


@dataclass
class Frame:
    """One moment of the scene, as drawn."""

    step: int
    sim_time: float
    joints: np.ndarray  # 7 arm angles, rad
    tcp: np.ndarray
    force: np.ndarray  # N, world axes
    contact: bool
    goal: np.ndarray | None
    trail: np.ndarray  # (k, 3): the TCP's last positions, the current one last
    powder: np.ndarray  # cells, sectors x bands
    vial_rotation: float
    status: str  # state, region and pass, as a line of text


class LiveState:
    """The latest frame of a live run, kept up to date message by message (cheaply: the frame is
    only built when a view asks for it)."""

    def __init__(self, scene: ScrapeScene, trail_length: int = 120) -> None:
        self.scene = scene
        self.state = "waiting"
        self.region = 0
        self.pass_index = 0
        self._last: TelemetryMessage | None = None
        self._trail: deque[list[float]] = deque(maxlen=trail_length)
        self._vial = VialTracker()
        self._powder: np.ndarray | None = None

    def update(self, msg: Message) -> bool:
        """Fold one message in; True when the drawn scene changed."""
        turned = self._vial.update(msg)
        if isinstance(msg, TelemetryMessage):
            self._last = msg
            self.region, self.pass_index = msg.region or 0, msg.pass_index or 0
            self._trail.append(msg.tcp)
        elif isinstance(msg, StateMessage):
            self.state = msg.state
        elif isinstance(msg, PowderMessage):
            self._powder = np.asarray(msg.cells, dtype=np.float64)
        else:
            return turned
        return True

    @property
    def frame(self) -> Frame | None:
        msg = self._last
        if msg is None:
            return None
        return Frame(
            step=msg.step,
            sim_time=msg.sim_time,
            joints=np.asarray(msg.joints, dtype=np.float64),
            tcp=np.asarray(msg.tcp, dtype=np.float64),
            force=np.asarray(msg.force, dtype=np.float64),
            contact=msg.contact,
            goal=np.asarray(msg.goal, dtype=np.float64) if len(msg.goal) == 3 else None,
            trail=np.array(self._trail, dtype=np.float64),
            powder=self.powder,
            vial_rotation=self._vial.rotation,
            status=self.status(),
        )

    @property
    def vial_rotation(self) -> float:
        return self._vial.rotation

    @property
    def powder(self) -> np.ndarray:
        if self._powder is None:
            self._powder = self.scene.initial_powder()
        return self._powder

    def status(self) -> str:
        return f"{self.state} · region {self.region + 1} · pass {self.pass_index + 1}"


class Trajectory:
    """Every telemetry frame of a recorded run, for a replay that can jump to any of them."""

    def __init__(self, scene: ScrapeScene, messages: Sequence[Message], trail_length: int = 120) -> None:
        self.scene = scene
        self.trail_length = trail_length
        frames = [m for m in messages if isinstance(m, TelemetryMessage)]
        if not frames:
            raise ValueError("no telemetry frames among the messages: nothing to replay")
        self.steps = np.array([f.step for f in frames])
        self.sim_time = np.array([f.sim_time for f in frames])
        self.joints = np.array([f.joints for f in frames], dtype=np.float64)
        self.tcp = np.array([f.tcp for f in frames], dtype=np.float64)
        self.force = np.array([f.force for f in frames], dtype=np.float64)
        self.contact = np.array([f.contact for f in frames])
        self.goal = np.array([f.goal if len(f.goal) == 3 else [np.nan] * 3 for f in frames], dtype=np.float64)
        # Powder maps, vial rotation and status change between frames: record (frame index, value).
        self._powder_at: list[int] = [0]
        self._powder: list[np.ndarray] = [scene.initial_powder()]
        self.vial_rotation = np.zeros(len(frames))
        self.status: list[str] = []
        live = LiveState(scene, trail_length=1)
        index = 0
        for msg in messages:
            live.update(msg)
            if isinstance(msg, PowderMessage):
                self._powder_at.append(index)
                self._powder.append(np.asarray(msg.cells, dtype=np.float64))
            elif isinstance(msg, TelemetryMessage):
                self.vial_rotation[index] = live.vial_rotation
                self.status.append(live.status())
                index += 1

    def __len__(self) -> int:
        return len(self.steps)

    def frame(self, index: int) -> Frame:
        index = int(np.clip(index, 0, len(self) - 1))
        goal = self.goal[index]
        # A powder map sent after frame i-1 (at the end of a pass) shows from frame i on.
        which = bisect.bisect_right(self._powder_at, index) - 1
        return Frame(
            step=int(self.steps[index]),
            sim_time=float(self.sim_time[index]),
            joints=self.joints[index],
            tcp=self.tcp[index],
            force=self.force[index],
            contact=bool(self.contact[index]),
            goal=None if np.isnan(goal).any() else goal,
            trail=self.tcp[max(0, index + 1 - self.trail_length) : index + 1],
            powder=self._powder[which],
            vial_rotation=float(self.vial_rotation[index]),
            status=self.status[index],
        )
