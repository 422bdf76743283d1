"""A training run's progress: its file (``progress.json``) and, for people, a bar in a terminal or
plain lines otherwise.

Progress is a :class:`~workflows.messages.ProgressMessage`. ``progress.json`` holds its training
fields (:func:`progress_record`, rewritten atomically at every heartbeat); :func:`read_progress`
reads it back as one.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, TextIO

from tqdm import tqdm

from workflows.files import read_json
from workflows.messages import ProgressMessage

PROGRESS_FILE = "progress.json"
TRAINING_PROGRESS = ("state", "steps", "total_steps", "steps_per_s", "eta_s", "stage", "heartbeat")


def progress_record(progress: ProgressMessage) -> dict[str, Any]:
    """What ``progress.json`` holds of a training run's progress (the service shows it as it is)."""
    return progress.model_dump(mode="json", include=set(TRAINING_PROGRESS))


def read_progress(run_dir: Path) -> ProgressMessage | None:
    """The run's last progress, from its ``progress.json``; None before the first, or if it is not
    a training run's progress."""
    record = read_json(run_dir / PROGRESS_FILE)
    if not isinstance(record, dict):
        return None
    try:
        return ProgressMessage.model_validate({k: v for k, v in record.items() if k in TRAINING_PROGRESS})
    except ValueError:
        return None


class ProgressPrinter:
    """A reporter for :class:`SupervisionCallback`: tqdm bar on a TTY, a line every ``every`` s else."""

    def __init__(self, label: str = "train", stream: TextIO | None = None, every: float = 10.0) -> None:
        self.stream = stream or sys.stderr
        self.label = label
        self.every = every
        self._bar: tqdm | None = None
        self._last = float("-inf")  # the first report is always printed
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def __call__(self, report: ProgressMessage) -> None:
        steps, total, rate = report.steps or 0, report.total_steps or 0, report.steps_per_s or 0.0
        eta_text = f"{report.eta_s:.0f} s" if report.eta_s is not None else "?"
        if self.tty:
            if self._bar is None:
                self._bar = tqdm(total=total, desc=self.label, unit="step", file=self.stream)
            self._bar.n = min(steps, total)
            self._bar.set_postfix(stage=report.stage, rate=f"{rate:.0f}/s", refresh=False)
            self._bar.refresh()
            if report.state != "running":
                self._bar.close()
            return
        now = time.monotonic()
        if report.state == "running" and now - self._last < self.every:
            return
        self._last = now
        share = 100.0 * steps / max(total, 1)
        print(
            f"{self.label}: {report.state} step {steps}/{total} ({share:.0f}%) "
            f"{rate:.1f} steps/s ETA {eta_text} stage {report.stage}",
            file=self.stream,
            flush=True,
        )
