"""A job's worker process: ``python -m server.worker <job directory>``.

Runs one job (``job.json``) outside the web process and talks to the service through the files of
server/jobs/channel.py only, so the job keeps running, safely, while the service restarts. A worker
does not stop when the service goes away: a scraping run keeps its own force limits and waits for an
operator when stuck, and the restarted service re-attaches to it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
from pathlib import Path

from server.jobs import channel
from server.jobs.worker_run import run_job

logger = logging.getLogger("scrapelab.worker")

LAUNCH_CONFIRM_S = 10.0  # how long a new worker waits for its launcher to record it


def lower_priority(nice: int) -> None:
    """Below the web process: requests stay fast while jobs use every core.

    .. warning:: A worker leads its own session, and Linux's autogroup scheduler shares the CPU
       between sessions before it looks at niceness: the session's own nice value must be set too.
    """
    if nice <= 0:
        return
    os.nice(nice)
    with contextlib.suppress(OSError):  # without the autogroup scheduler, the niceness alone counts
        Path("/proc/self/autogroup").write_text(f"{nice}\n")


def limit_threads(threads: str | None) -> None:
    """The job's share of the cores for torch's and the BLAS libraries' thread pools, which read it
    from the environment when they load.

    .. warning:: Do not import torch here to call ``torch.set_num_threads``: that import takes a
       second or more, before the job's first message, and a scripted scraping run needs no torch.
    """
    if not threads:
        return
    for variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[variable] = threads
    torch = sys.modules.get("torch")  # loaded already (it is not, from ``python -m server.worker``)
    if torch is not None:
        torch.set_num_threads(int(threads))


def confirmed_by_launcher(run_dir: Path, timeout: float = LAUNCH_CONFIRM_S) -> bool:
    """Whether the service that started this worker recorded its id (``worker_id``) in the job's
    directory, where any supervisor finds it again; waits up to ``timeout`` seconds for it."""
    deadline = time.monotonic() + timeout
    while True:
        worker_id = channel.read_worker_id(run_dir)
        if worker_id is not None and worker_id.partition(":")[0] == str(os.getpid()):
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)


def main(argv: list[str]) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if len(argv) != 1:
        print("usage: python -m server.worker <job directory>", file=sys.stderr)
        return 2
    run_dir = Path(argv[0]).resolve()
    lower_priority(int(os.environ.get("SCRAPELAB_WORKER_NICE", "0")))
    limit_threads(os.environ.get("SCRAPELAB_TORCH_THREADS"))
    job = channel.read_job_file(run_dir)
    if not confirmed_by_launcher(run_dir, float(os.environ.get("SCRAPELAB_LAUNCH_CONFIRM_S", LAUNCH_CONFIRM_S))):
        # Its supervisor died between starting it and recording it: nobody would find this worker
        # again to follow or stop it, and the next supervisor queues the job again. It must not run,
        # nor write in the job's directory, which the job's next worker owns (only its log says why).
        logger.error(
            "job %s: its supervisor never recorded worker %d (it stopped while starting it): not run",
            job["id"],
            os.getpid(),
        )
        return 3
    return run_job(run_dir, job)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
