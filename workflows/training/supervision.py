"""Supervision hooks of a training run, in one stable-baselines3 callback.

Stop flag (SIGTERM, or a ``STOP`` file in the run directory), heartbeat and progress (an atomically
rewritten ``progress.json``, and a reporter for the terminal), and periodic checkpoints.

Progress is a :class:`~workflows.messages.ProgressMessage` (``progress.json``: see
:mod:`workflows.training.progress`).
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType

from stable_baselines3.common.callbacks import BaseCallback

from workflows.files import atomic_write_json
from workflows.messages import ProgressMessage
from workflows.stop_signals import on_stop_signal
from workflows.training.artifacts import save_model_atomically
from workflows.training.progress import PROGRESS_FILE, progress_record

Reporter = Callable[[ProgressMessage], None]


class StopFlag:
    """Set by SIGTERM/SIGINT (when installed) or by a ``STOP`` file appearing in the run directory."""

    def __init__(self, stop_file: Path | None = None) -> None:
        self._event = threading.Event()
        self.stop_file = stop_file
        self.reason = ""
        self._last_check = float("-inf")

    def set(self, reason: str) -> None:
        self.reason = self.reason or reason
        self._event.set()

    def install_signal_handlers(self) -> None:
        def handler(signum: int, _frame: FrameType | None) -> None:
            self.set(f"signal {signal.Signals(signum).name}")

        on_stop_signal(handler)

    def is_set(self) -> bool:
        now = time.monotonic()
        if self.stop_file is not None and now - self._last_check > 0.25:
            self._last_check = now
            if self.stop_file.exists():
                self.set("stop requested")
        return self._event.is_set()


class SupervisionCallback(BaseCallback):
    """Stop flag, heartbeat, progress and checkpoint, checked every step.

    .. warning:: Returning False from ``_on_step`` ends ``learn()``; the caller decides what a stop
       means (it saves a final checkpoint and records why), the callback only notices it.
    """

    def __init__(
        self,
        run_dir: Path,
        stop: StopFlag,
        total_steps: int,
        stage: Callable[[], str],
        reporter: Reporter | None = None,
        checkpoint_every: int = 5_000,
        heartbeat_every: float = 1.0,
    ) -> None:
        super().__init__()
        self.run_dir = run_dir
        self.stop = stop
        self.total_steps = total_steps
        self.stage = stage
        self.reporter = reporter
        self.checkpoint_every = checkpoint_every
        self.heartbeat_every = heartbeat_every
        self._started = time.monotonic()
        self._start_steps = 0
        self._last_beat = float("-inf")
        self._last_checkpoint = 0

    def _on_training_start(self) -> None:
        self._started = time.monotonic()
        self._start_steps = self.num_timesteps

    def progress(self, state: str = "running") -> ProgressMessage:
        elapsed = max(time.monotonic() - self._started, 1e-9)
        done = self.num_timesteps - self._start_steps
        rate = done / elapsed
        remaining = max(self.total_steps - self.num_timesteps, 0)
        now = time.time()
        return ProgressMessage(
            t=now,
            state=state,
            steps=self.num_timesteps,
            total_steps=self.total_steps,
            steps_per_s=round(rate, 2),
            eta_s=round(remaining / rate, 1) if rate > 0 else None,
            stage=self.stage(),
            heartbeat=now,
        )

    def beat(self, state: str = "running") -> None:
        report = self.progress(state)
        atomic_write_json(self.run_dir / PROGRESS_FILE, progress_record(report))
        if self.reporter is not None:
            self.reporter(report)

    def checkpoint(self) -> None:
        save_model_atomically(self.model, self.run_dir / "model_latest.zip")
        self._last_checkpoint = self.num_timesteps

    def _on_step(self) -> bool:
        now = time.monotonic()
        if now - self._last_beat >= self.heartbeat_every:
            self._last_beat = now
            self.beat()
        if self.num_timesteps - self._last_checkpoint >= self.checkpoint_every:
            self.checkpoint()
        return not self.stop.is_set()
