"""A training run's progress: its file, its messages (one run or an experiment's seeds), and the
reports people read (a bar in a terminal, plain lines in a log)."""

import io
import json

from workflows.jobs import TrainingWatcher
from workflows.messages import MetricsMessage, ProgressMessage
from workflows.training.progress import ProgressPrinter, progress_record, read_progress


class FakeTerminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def report(steps: int, state: str = "running") -> ProgressMessage:
    return ProgressMessage(
        state=state, steps=steps, total_steps=1000, steps_per_s=50.0, eta_s=10.0, stage="top", heartbeat=1.0
    )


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


def test_the_progress_file_holds_the_training_fields_and_reads_back(tmp_path):
    record = progress_record(report(100))
    assert record == {
        "state": "running",
        "steps": 100,
        "total_steps": 1000,
        "steps_per_s": 50.0,
        "eta_s": 10.0,
        "stage": "top",
        "heartbeat": 1.0,
    }
    assert read_progress(tmp_path) is None  # not written yet
    (tmp_path / "progress.json").write_text('{"state": "run')  # not a whole file: never read as one
    assert read_progress(tmp_path) is None
    (tmp_path / "progress.json").write_text(json.dumps(record))
    again = read_progress(tmp_path)
    assert again is not None and progress_record(again) == record


def _seed_run(run_dir, steps: int, state: str, evals: int) -> None:
    run_dir.mkdir(parents=True)
    progress = ProgressMessage(state=state, steps=steps, total_steps=400, steps_per_s=20.0, stage="main")
    (run_dir / "progress.json").write_text(json.dumps(progress_record(progress)))
    lines = [json.dumps({"type": "eval", "steps": 100 * (i + 1), "success_rate": 0.5}) + "\n" for i in range(evals)]
    (run_dir / "metrics.jsonl").write_text("".join(lines) + '{"type": "ev')  # the last line still being written


def test_an_experiments_files_become_metrics_per_seed_and_one_progress(tmp_path):
    _seed_run(tmp_path / "seed_0", 200, "running", evals=2)
    _seed_run(tmp_path / "seed_1", 400, "completed", evals=1)
    sent: list = []
    watcher = TrainingWatcher(tmp_path, [0, 1], sent.append)
    watcher.poll()
    watcher.poll()  # nothing new: each evaluation is sent once
    metrics = [m for m in sent if isinstance(m, MetricsMessage)]
    assert [(m.seed, m.record["steps"]) for m in metrics] == [("seed_0", 100), ("seed_0", 200), ("seed_1", 100)]
    progress = [m for m in sent if isinstance(m, ProgressMessage)]
    assert len(progress) == 2
    combined = progress[-1]
    # a finished seed adds its steps, not its rate
    assert (combined.steps, combined.total_steps, combined.steps_per_s) == (600, 800, 20.0)
    assert combined.eta_s == 10.0
    assert combined.seeds is not None and combined.seeds["seed_1"]["state"] == "completed"


def test_one_runs_files_become_its_own_progress(tmp_path):
    _seed_run(tmp_path / "run", 200, "running", evals=1)
    sent: list = []
    TrainingWatcher(tmp_path / "run", None, sent.append).poll()
    assert isinstance(sent[0], MetricsMessage) and sent[0].seed is None
    assert isinstance(sent[-1], ProgressMessage) and (sent[-1].steps, sent[-1].stage) == (200, "main")
