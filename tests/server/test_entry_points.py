"""The service's child programs (``python -m server.worker``, ``server.recording_rebuild``,
``server.replay``) called in this process: what each does with a job directory, without a Python
start per case. Their process behaviour (signals, a real worker's exit code) is tested with real
processes in test_supervision.py, test_recording_rebuild.py and test_replay_idle.py."""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from server import recording_rebuild, replay, worker
from server.jobs import channel
from server.telemetry import free_port
from tests.server.test_recording_rebuild import killed_before_its_recorder_started
from tests.telemetry.conftest import column, tiny_params
from workflows.messages import EventMessage, to_wire


@pytest.fixture
def sigterm_kept() -> Iterator[None]:
    """The programs set their own SIGTERM handler: the test's process gets its own back."""
    before = signal.getsignal(signal.SIGTERM)
    yield
    signal.signal(signal.SIGTERM, before)


def test_a_worker_needs_its_job_directory_and_a_launcher_that_recorded_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert worker.main([]) == 2 and "usage: python -m server.worker <job directory>" in capsys.readouterr().err
    run_dir = tmp_path / "job"
    channel.write_job_file(run_dir, "orphan", "scrape", {"policy": "scripted", "regions": 1, "passes": 1})
    channel.write_worker_id(run_dir, f"{os.getpid() + 1}:someone-else")  # another worker's id, not this one's
    monkeypatch.setenv("SCRAPELAB_LAUNCH_CONFIRM_S", "0.2")
    assert worker.main([str(run_dir)]) == 3  # never recorded: it must not run
    assert channel.read_exit(run_dir) is None and channel.read_messages(run_dir, 0)[0] == []
    assert channel.heartbeat_age(run_dir) is None


def test_a_workers_share_of_the_cores_reaches_torchs_thread_pools(monkeypatch: pytest.MonkeyPatch) -> None:
    for variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.delenv(variable, raising=False)  # and as they were after the test
    worker.limit_threads(None)
    assert "OMP_NUM_THREADS" not in os.environ
    torch = sys.modules.get("torch")  # loaded already where other tests trained
    threads_before = torch.get_num_threads() if torch is not None else 0
    try:
        worker.limit_threads("1")
        assert os.environ["OMP_NUM_THREADS"] == os.environ["MKL_NUM_THREADS"] == "1"
        if torch is not None:
            assert torch.get_num_threads() == 1
    finally:
        if torch is not None:
            torch.set_num_threads(threads_before)


def test_a_recording_is_rebuilt_from_a_runs_messages(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run_dir = tmp_path / "abc123"
    sent = killed_before_its_recorder_started(run_dir)
    assert recording_rebuild.main([str(run_dir)]) == 0
    assert f"{len(sent)} telemetry frames" in capsys.readouterr().out
    assert sorted(column(run_dir / "recording.rrd", "/force", "Scalars:scalars")) == [frame.step for frame in sent]
    assert [p.name for p in run_dir.iterdir() if p.name.startswith(".")] == []  # no partial file left


def test_a_rebuild_says_when_there_is_nothing_to_record_or_nothing_to_read(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    early = tmp_path / "early"
    channel.write_job_file(early, "early", "scrape", tiny_params().model_dump(mode="json", by_alias=True))
    (early / channel.MESSAGES).write_text(json.dumps(to_wire(EventMessage(kind="tool_taken", message="taken"))) + "\n")
    assert recording_rebuild.main([str(early)]) == 1 and not (early / "recording.rrd").exists()
    training = tmp_path / "training"
    channel.write_job_file(training, "training", "train", {})
    assert recording_rebuild.main([str(training)]) == 2
    assert "a train job, not a scraping run" in capsys.readouterr().err
    assert recording_rebuild.main([str(tmp_path / "missing")]) == 2
    assert "cannot rebuild the recording of" in capsys.readouterr().err


def test_a_replay_serves_its_view_then_ends_when_nobody_watches(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], sigterm_kept: None
) -> None:
    run_dir = tmp_path / "abc123"
    killed_before_its_recorder_started(run_dir)
    port = free_port()
    pages: list[int] = []
    ended = threading.Event()

    def look() -> None:  # a plain page load: not a viser client, so the replay stays idle
        with httpx.Client(timeout=5) as client:
            while not pages and not ended.is_set():
                try:
                    pages.append(client.get(f"http://127.0.0.1:{port}/").status_code)
                except httpx.TransportError:
                    time.sleep(0.05)

    looker = threading.Thread(target=look, daemon=True)
    looker.start()
    try:
        # Idle for 5 s from the start: time enough, on a loaded machine, for the page to be seen.
        assert replay.main([str(run_dir), "--port", str(port), "--idle-exit", "5"]) == 0
    finally:
        ended.set()
        looker.join(timeout=30)
    assert pages == [200], "the replay never served its page"
    assert "no browser for 5 s: the replay ends" in capsys.readouterr().err


def test_a_replay_of_what_is_not_a_scraping_run_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    training = tmp_path / "training"
    channel.write_job_file(training, "training", "train", {})
    assert replay.main([str(training), "--port", str(free_port())]) == 2
    assert "cannot replay" in (err := capsys.readouterr().err) and "not a scraping run" in err
