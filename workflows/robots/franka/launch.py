"""Start a franky-sim scraping rig (``scrapelab franka-sim``) as a child process, for tests and
benchmarks: it returns once the rig listens (libfranka's ports and the side channel)."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Sequence


def spawn_rig(host: str, side_port: int, extra: Sequence[str] = ()) -> subprocess.Popen[str]:
    """The rig's process, listening; raises RuntimeError when it exits before saying it is ready."""
    process = subprocess.Popen(
        [sys.executable, "-m", "scrapelab.cli", "franka-sim", "--host", host, "--side-port", str(side_port), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    assert process.stdout is not None
    line = process.stdout.readline()  # the rig's one line, once both servers listen
    if not line or not json.loads(line).get("ready"):
        process.kill()
        code = process.wait(30)
        raise RuntimeError(f"the franky-sim rig did not start (exit code {code}): run it by hand to see why")
    return process


def stop_rig(process: subprocess.Popen[str], timeout_s: float = 10.0) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout_s)
