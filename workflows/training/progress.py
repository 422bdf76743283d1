"""Progress for people: a bar in a terminal, plain lines otherwise."""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO

from tqdm import tqdm


class ProgressPrinter:
    """A reporter for :class:`SupervisionCallback`: tqdm bar on a TTY, a line every ``every`` s else."""

    def __init__(self, label: str = "train", stream: TextIO | None = None, every: float = 10.0) -> None:
        self.stream = stream or sys.stderr
        self.label = label
        self.every = every
        self._bar: tqdm | None = None
        self._last = float("-inf")  # the first report is always printed
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def __call__(self, report: dict[str, Any]) -> None:
        eta = report.get("eta_s")
        eta_text = f"{eta:.0f} s" if eta is not None else "?"
        if self.tty:
            if self._bar is None:
                self._bar = tqdm(total=report["total_steps"], desc=self.label, unit="step", file=self.stream)
            self._bar.n = min(report["steps"], report["total_steps"])
            self._bar.set_postfix(stage=report["stage"], rate=f"{report['steps_per_s']:.0f}/s", refresh=False)
            self._bar.refresh()
            if report["state"] != "running":
                self._bar.close()
            return
        now = time.monotonic()
        if report["state"] == "running" and now - self._last < self.every:
            return
        self._last = now
        share = 100.0 * report["steps"] / max(report["total_steps"], 1)
        print(
            f"{self.label}: {report['state']} step {report['steps']}/{report['total_steps']} ({share:.0f}%) "
            f"{report['steps_per_s']:.1f} steps/s ETA {eta_text} stage {report['stage']}",
            file=self.stream,
            flush=True,
        )
