"""What a job's worker does once its launcher has recorded it: the job's run, with its heartbeat and
its commands while it runs, and its end reported (a result message, then ``exit.json``).

The body of a worker process (``server/worker.py``, locally or on a Ray node) and of an inline
worker's thread (``inline_executor.py``): one place, so a job is run the same way wherever it runs.
"""

from __future__ import annotations

import logging
import time
import traceback
from pathlib import Path
from typing import Any

from server.jobs import channel
from workflows.jobs import RUNNERS, Stopped
from workflows.messages import ResultMessage
from workflows.protocols import CommandQueue

logger = logging.getLogger("scrapelab.worker")


def run_job(run_dir: Path, job: dict[str, Any]) -> int:
    """Run ``job`` (its job.json) in ``run_dir``; the worker's exit code: 0 when the job succeeded."""
    heartbeat = channel.Heartbeat(run_dir)
    heartbeat.start()
    sink = channel.MessageWriter(run_dir)
    started = time.time()
    reported: list[dict[str, Any]] = []

    def report(outcome: dict[str, Any]) -> None:
        """The job's end, for the service: a result message, then exit.json (its record of truth)."""
        if reported:
            return
        outcome["duration_s"] = round(time.time() - started, 3)
        sink(ResultMessage(state=outcome["state"], reason=outcome["reason"], summary=outcome.get("result")))
        channel.write_exit(run_dir, outcome)
        reported.append(outcome)

    commands = CommandQueue()
    reader = channel.CommandFileReader(run_dir, commands)
    reader.start()
    try:
        try:
            # A scraping job's robot as the service resolved it at submission (job.json), never re-read.
            robot = {"robot": job["robot"]} if job.get("robot") is not None else {}
            outcome = RUNNERS[job["kind"]](run_dir, job["params"], sink, commands, report, **robot)
        except Stopped as stop:
            outcome = {"state": "aborted", "reason": f"stopped by {stop}", "result": None}
        except Exception as err:  # the job failed: record why, for the service and the operator
            logger.exception("job %s failed", job["id"])
            outcome = {
                "state": "failed",
                "reason": f"{type(err).__name__}: {err}",
                "result": None,
                "traceback": traceback.format_exc(limit=8),
            }
        report(outcome)
        sink.close()
    finally:
        reader.stop()
        heartbeat.stop()
    return 0 if outcome["state"] == "succeeded" else 1
