"""The inline executor: real job runners in threads of the service, heard through the same job
directory, and honest about what a thread cannot take (a kill is an exception in its thread)."""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from server.jobs import channel
from server.jobs.inline_executor import InlineExecutor
from server.settings import Settings
from tests.server.conftest import SMALL_SCRAPE, STUCK_SCRAPE, Api, make_settings, running_service, wait_for
from workflows import jobs, stop_signals


def test_a_scraping_job_runs_in_a_thread_and_leaves_the_files_a_worker_process_would(service: Api) -> None:
    assert service.settings.executor == "inline"
    job = service.submit("scrape", SMALL_SCRAPE)
    done = service.wait(job["id"], "succeeded")
    assert done["result"]["regions_scraped"] == [0, 1], done["result"]
    run_dir = Path(service.settings.data_dir) / "jobs" / job["id"]
    assert channel.read_worker_id(run_dir).startswith("inline:")
    exit_record = channel.read_exit(run_dir)
    assert exit_record is not None and exit_record["state"] == "succeeded"
    assert (run_dir / "recording.rrd").stat().st_size > 0
    # Its heartbeat and command reader end with it: nothing of the job keeps running.
    wait_for(
        lambda: not [t for t in threading.enumerate() if t.name.startswith(("inline-worker", "job-"))],
        what="the job's threads to end",
    )


def test_an_abort_reaches_a_run_that_waits_for_a_person(service: Api) -> None:
    job = service.submit("scrape", STUCK_SCRAPE)
    service.wait(job["id"], "needs_attention")
    assert service.post(job["id"], "abort").status_code == 200
    done = service.wait(job["id"], "aborted")
    assert done["exit_reason"] == "aborted by olive"


def hanging_runner(run_dir: Path, params: dict[str, Any], sink: Any, commands: Any, report: Any) -> dict[str, Any]:
    """A job that hears nothing: no stop handler, never reads its commands."""
    while True:
        time.sleep(0.01)


def test_a_job_that_ignores_its_abort_is_killed_and_the_kill_is_reported_as_such(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(jobs.RUNNERS, "evaluate", hanging_runner)
    settings = make_settings(tmp_path / "data", abort_grace_s=0.5, kill_grace_s=0.5)
    with running_service(settings) as api:
        job = api.submit("evaluate", {"episodes": 1})
        api.wait(job["id"], "running")
        assert api.post(job["id"], "abort").status_code == 200
        done = api.wait(job["id"], "aborted", "failed", timeout=60)
    assert "SIGTERM" in done["exit_reason"] or "aborted by olive" in done["exit_reason"], done["exit_reason"]
    # The thread took the kill: it wrote no end of its own, as a killed process would not.
    assert channel.read_exit(Path(settings.data_dir) / "jobs" / job["id"]) is None


def thread_starting_runner(run_dir: Path, params: dict[str, Any], sink: Any, commands: Any, report: Any) -> Any:
    """A job that hears nothing and starts thread after thread: a thread being started shares its
    parent's ident for a moment, where one raise of a kill can miss the job's own thread."""
    while True:
        helper = threading.Thread(target=lambda: None)
        helper.start()
        helper.join()


def test_a_kill_reaches_a_job_that_keeps_starting_threads(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(jobs.RUNNERS, "evaluate", thread_starting_runner)
    settings = make_settings(tmp_path / "data", abort_grace_s=0.5, kill_grace_s=0.5)
    with running_service(settings) as api:
        for _ in range(3):
            job = api.submit("evaluate", {"episodes": 1})
            api.wait(job["id"], "running", until=lambda j: j["heartbeat_at"] is not None)
            assert api.post(job["id"], "abort").status_code == 200
            done = api.wait(job["id"], "aborted", "failed", timeout=60)
            assert "aborted by olive" in done["exit_reason"], done["exit_reason"]


def test_a_stop_signal_runs_the_jobs_handler_and_its_exception_surfaces_in_the_job() -> None:
    class Stopped(Exception):
        pass

    seen: list[str] = []
    ready = threading.Event()

    def job() -> None:
        def on_stop(signum: int, _frame: Any) -> None:
            raise Stopped(f"signal {signal.Signals(signum).name}")

        stop_signals.on_stop_signal(on_stop)
        ready.set()
        try:
            while True:
                time.sleep(0.01)
        except Stopped as err:
            seen.append(str(err))

    thread = threading.Thread(target=job)
    thread.start()
    ready.wait(10)
    assert stop_signals.deliver(thread.ident or 0, signal.SIGTERM)
    thread.join(30)
    assert seen == ["signal SIGTERM"]
    stop_signals.forget(thread.ident or 0)
    assert not stop_signals.deliver(thread.ident or 0, signal.SIGTERM)


def test_in_the_main_thread_a_stop_handler_is_the_processes_own() -> None:
    calls: list[int] = []
    restore = stop_signals.on_stop_signal(lambda signum, _frame: calls.append(signum), (signal.SIGUSR1,))
    try:
        signal.raise_signal(signal.SIGUSR1)
    finally:
        restore()
    assert calls == [signal.SIGUSR1]
    assert signal.getsignal(signal.SIGUSR1) is signal.SIG_DFL


def test_a_service_started_again_in_the_same_process_reattaches_to_a_running_inline_job(settings: Settings) -> None:
    with running_service(settings) as first:
        job = first.submit("scrape", STUCK_SCRAPE)
        first.wait(job["id"], "needs_attention")
    with running_service(settings) as second:
        assert second.job(job["id"])["state"] == "needs_attention"
        assert second.post(job["id"], "abort").status_code == 200
        assert second.wait(job["id"], "aborted")["exit_reason"] == "aborted by olive"


def test_a_service_in_another_process_finds_no_inline_worker_to_reattach_to(settings: Settings) -> None:
    executor = InlineExecutor()
    assert executor.attach("inline:1:999999", Path(settings.data_dir)) is None


def test_a_run_in_a_thread_is_told_what_a_worker_process_is_told_its_3d_view_answers(tmp_path: Path) -> None:
    """The service's word to a job (here its viser port) reaches a thread, which has no environment
    of its own (workflows/job_environ.py); the service's own environment is left as it was."""
    import os

    import httpx

    from server.telemetry import free_port

    settings = make_settings(tmp_path / "data", viser_view=True, port=free_port())
    with running_service(settings) as api:
        job = api.submit("scrape", STUCK_SCRAPE)
        waiting = api.wait(job["id"], "needs_attention")
        view = waiting["viewers"]["viser"]
        assert view and view.startswith("http://127.0.0.1:")

        def answers() -> bool:
            try:
                return httpx.get(view, timeout=5).status_code == 200
            except httpx.HTTPError:
                return False

        wait_for(answers, 60, "the run's 3D view to answer")
        assert "SCRAPELAB_VISER_PORT" not in os.environ
        assert api.post(job["id"], "abort").status_code == 200
        api.wait(job["id"], "aborted")


@pytest.mark.process  # a process of its own, to see how it exits
def test_a_process_that_exits_with_a_job_still_running_in_a_thread_exits_cleanly(tmp_path: Path) -> None:
    """Jobs left running in threads (one scraping, in pybullet's stepping; one waiting for a person)
    are killed and waited for at the process's exit: a thread cannot outlive its process, and one
    left in native code while the interpreter finalises can crash it after a clean run."""
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(
        f"""
        from pathlib import Path
        from tests.server.conftest import STUCK_SCRAPE, make_settings, running_service
        settings = make_settings(Path({str(tmp_path / "data")!r}), executor="inline")
        with running_service(settings) as api:
            stuck = api.submit("scrape", STUCK_SCRAPE)
            api.wait(stuck["id"], "needs_attention")
            busy = api.submit("scrape", {{"policy": "scripted", "regions": 24, "passes": 5}})
            api.wait(busy["id"], "running", until=lambda job: job["progress"].get("run_state") == "scraping")
            print("left running:", stuck["id"], busy["id"], flush=True)
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=Path(__file__).parents[2]
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert "left running:" in done.stdout
    assert "terminate called" not in done.stderr and "Fatal Python error" not in done.stderr


def test_a_kill_waits_for_the_import_under_way_so_the_next_job_finds_the_module_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A kill raised inside an import would leave the module half made in ``sys.modules``, and the
    next job to import it (torch, say) would die of "partially initialized module"."""
    import importlib
    import sys

    from server.jobs import inline_executor

    gate = tmp_path / "gate"
    (tmp_path / "slow_to_import.py").write_text(
        f"import pathlib, time\nwhile not pathlib.Path({str(gate)!r}).exists():\n    time.sleep(0.01)\nWHOLE = True\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "slow_to_import", raising=False)
    deferred = []
    seen_importing = inline_executor._unsafe_to_kill

    def importing(ident: int) -> bool:
        busy = seen_importing(ident)
        deferred.append(busy)
        return busy

    monkeypatch.setattr(inline_executor, "_unsafe_to_kill", importing)
    ended: list[str] = []

    def job() -> None:
        try:
            importlib.import_module("slow_to_import")
            while True:  # the job goes on after its import: the kill lands here
                time.sleep(0.01)
        except inline_executor.Killed:
            ended.append("killed")

    worker = inline_executor.InlineWorker(tmp_path, "inline:test")
    worker.thread = threading.Thread(target=job, daemon=True)
    worker.thread.start()
    ident = worker.thread.ident
    assert ident is not None
    wait_for(lambda: seen_importing(ident), what="the job to be importing")
    worker.send_signal(signal.SIGKILL)
    wait_for(lambda: deferred.count(True) >= 2, what="the kill to be held back during the import")
    gate.touch()
    worker.thread.join(timeout=30)
    assert ended == ["killed"]  # killed all the same, once the import was done
    assert sys.modules["slow_to_import"].WHOLE is True
    monkeypatch.delitem(sys.modules, "slow_to_import")


LISTENING = threading.Event()


def stopped_by_its_signal_runner(run_dir: Path, params: dict[str, Any], sink: Any, commands: Any, report: Any) -> Any:
    """A job that never reads its commands and stops on SIGTERM, saying so as a run does."""
    stopped = threading.Event()
    stop_signals.on_stop_signal(lambda _signum, _frame: stopped.set())
    LISTENING.set()
    while not stopped.wait(0.01):
        pass
    return {"state": "aborted", "reason": "aborted by signal SIGTERM", "result": None}


def test_a_run_stopped_by_the_escalation_of_an_abort_names_the_operator(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The run heard only the SIGTERM that escalated the operator's abort: its end names the operator
    who aborted it, not the signal."""
    monkeypatch.setitem(jobs.RUNNERS, "evaluate", stopped_by_its_signal_runner)
    settings = make_settings(tmp_path / "data", abort_grace_s=0.5, kill_grace_s=30.0)
    with running_service(settings) as api:
        job = api.submit("evaluate", {"episodes": 1})
        assert LISTENING.wait(60), "the job never began"  # its handler is set: SIGTERM stops it in order
        assert api.post(job["id"], "abort").status_code == 200
        done = api.wait(job["id"], "aborted", timeout=60)
    assert done["exit_reason"] == "aborted by olive (its worker was sent SIGTERM)", done["exit_reason"]
