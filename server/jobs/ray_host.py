"""A job's host on a Ray node: the worker's parent there, and the service's hands on its directory.

The Ray executor (ray_executor.py) makes one detached, named actor of this class per job, on the
node the job needs (the one that holds its robot). It starts ``python -m server.worker <dir>`` in
its own process group in a directory of that node, and serves the files of channel.py to the
service, which shares no filesystem with the node: messages, heartbeat, exit record, worker id and
log out, commands in, and at the end every file of the job, copied back to the service's directory.

Plain Python, no Ray import: the driver wraps it with ``ray.remote`` (ray_driver.py), and the
tests of the service drive it as Ray does.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from server.jobs import channel
from server.jobs.executor import process_start_time
from server.jobs.transport import JobDirectory
from workflows.files import append_jsonl
from workflows.processes import die_with_parent

NODE_JOBS_DIR = "SCRAPELAB_RAY_JOBS_DIR"  # where a node keeps its jobs' directories (set at `ray start`)
POLICY_INPUT = "input_policy.zip"  # a trained policy the job names, brought from the service's machine


def job_inputs(job: dict[str, Any]) -> dict[str, bytes]:
    """The files of the service's machine that a job names and its node cannot read: a trained
    policy (``job:<id>``, ``job:<id>/seed:<n>``, ``job:<id>/best`` are resolved to the path of a
    ``policy.zip`` in the service's data directory when the job is submitted). Shipped policies
    (by name) are in every node's scrapelab and need nothing."""
    policy = (job.get("params") or {}).get("policy")
    if isinstance(policy, str) and Path(policy).is_file():
        return {POLICY_INPUT: Path(policy).read_bytes()}
    return {}


def node_jobs_dir(node_id: str) -> Path:
    """A node's own directory of job directories: ``$SCRAPELAB_RAY_JOBS_DIR``, or one in the temporary
    directory named after the node (two nodes on one machine, as in the tests, keep theirs apart)."""
    configured = os.environ.get(NODE_JOBS_DIR)
    return Path(configured) if configured else Path(tempfile.gettempdir()) / "scrapelab-ray-jobs" / node_id[:12]


class JobHost(JobDirectory):
    """One job's worker on this node, and its directory (read as a local worker's: JobDirectory)."""

    def __init__(self, job_id: str, node_id: str) -> None:
        super().__init__(node_jobs_dir(node_id) / job_id)
        self.job_id = job_id
        self.node_id = node_id
        self.process: subprocess.Popen[bytes] | None = None
        self.worker_id: str | None = None

    # -- the worker -----------------------------------------------------------------------------
    def start(self, job: dict[str, Any], env: dict[str, str], inputs: dict[str, bytes] | None = None) -> str:
        """Write the job's ``job.json`` here (with ``inputs``, the files it names on the service's
        machine: see ``job_inputs``), start its worker, record its id; the worker's id."""
        if self.process is not None:  # a retried call: one worker per job
            assert self.worker_id is not None
            return self.worker_id
        self.run_dir.mkdir(parents=True, exist_ok=True)
        for name, data in (inputs or {}).items():
            (self.run_dir / name).write_bytes(data)
        if inputs and POLICY_INPUT in inputs:  # the worker reads the copy on this node
            job = {**job, "params": {**job["params"], "policy": str(self.run_dir / POLICY_INPUT)}}
        channel.write_job_file(self.run_dir, job["id"], job["kind"], job["params"], job.get("robot"))
        with open(self.run_dir / channel.LOG, "ab") as log:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "server.worker", str(self.run_dir)],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env={**os.environ, **env},
                cwd=self.run_dir,
                start_new_session=True,
                close_fds=True,
                preexec_fn=die_with_parent,  # only prctl: safe between fork and exec
            )
        pid = self.process.pid
        # pid:start time, as the local executor's (the worker checks the pid), and where it runs.
        self.worker_id = f"{pid}:{process_start_time(pid) or '?'}@{self.node_id[:12]}"
        try:
            channel.write_worker_id(self.run_dir, self.worker_id)
        except OSError:
            self._kill_group(signal.SIGKILL)
            self.process.wait()
            raise
        return self.worker_id

    def poll(self) -> dict[str, Any] | None:
        """None while the worker runs; its exit code or signal once it has ended."""
        if self.process is None:
            return {"code": None, "signal": None}
        code = self.process.poll()
        if code is None:
            return None
        self._kill_group(signal.SIGKILL)  # whatever it started and left behind
        if code < 0:
            return {"code": None, "signal": signal.Signals(-code).name}
        return {"code": code, "signal": None}

    def send_signal(self, signum: int) -> None:
        if self.process is not None and self.process.poll() is None:
            self._kill_group(signal.Signals(signum))

    def _kill_group(self, sig: signal.Signals) -> None:
        if self.process is not None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.process.pid, sig)

    # -- the files of channel.py (the rest are JobDirectory's) ---------------------------------------
    def send_wire(self, wire: dict[str, Any]) -> None:
        """A command as the service sent it over Ray: already in its wire form."""
        append_jsonl(self.run_dir / channel.COMMANDS, wire)

    # -- the job's files, for the copy back -------------------------------------------------------
    def list_files(self) -> list[tuple[str, int]]:
        """Every file of the job's directory (relative path, size), the channel's own included."""
        found = []
        for path in sorted(self.run_dir.rglob("*")):
            if path.is_file() and not path.is_symlink():
                found.append((path.relative_to(self.run_dir).as_posix(), path.stat().st_size))
        return found

    def read_chunk(self, relative: str, offset: int, size: int) -> bytes:
        path = (self.run_dir / relative).resolve()
        if not path.is_relative_to(self.run_dir.resolve()):
            raise ValueError(f"{relative!r} is outside the job's directory")
        with open(path, "rb") as handle:
            handle.seek(offset)
            return handle.read(size)

    def remove(self) -> None:
        """The job's files were copied back: this node forgets them."""
        shutil.rmtree(self.run_dir, ignore_errors=True)
