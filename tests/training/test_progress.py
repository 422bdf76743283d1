"""Progress reports: a bar in a terminal, plain lines in a log."""

import io

from workflows.training.progress import ProgressPrinter


class FakeTerminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def report(steps: int, state: str = "running") -> dict:
    return {"state": state, "steps": steps, "total_steps": 1000, "steps_per_s": 50.0, "eta_s": 10.0, "stage": "top"}


def test_plain_lines_when_not_a_terminal():
    stream = io.StringIO()
    printer = ProgressPrinter("tqc seed 0", stream=stream, every=3600)
    printer(report(100))
    printer(report(200))  # within `every`: not repeated
    printer(report(1000, "completed"))
    lines = stream.getvalue().splitlines()
    assert lines == [
        "tqc seed 0: running step 100/1000 (10%) 50.0 steps/s ETA 10 s stage top",
        "tqc seed 0: completed step 1000/1000 (100%) 50.0 steps/s ETA 10 s stage top",
    ]


def test_a_progress_bar_in_a_terminal():
    stream = FakeTerminal()
    printer = ProgressPrinter("tqc seed 0", stream=stream)
    printer(report(500))
    printer(report(1000, "completed"))
    text = stream.getvalue()
    assert "%|" in text and "500/1000" in text and "stage=top" in text
