#!/usr/bin/env python3
"""Run a command so that it ends within a deadline and nothing it started outlives it.

usage: scripts/contain.py [--deadline SECONDS] [--grace SECONDS] -- COMMAND [ARG ...]

What CI needs from a test run, whatever a test leaves behind:

- **It ends.** At the deadline the command gets SIGINT (pytest then still prints its summary and
  its slowest tests); ``--grace`` seconds later, everything left gets SIGKILL. Before the SIGINT the
  Python stacks of every process of the run are printed (py-spy, where installed), so a hang says
  where it is.
- **Nothing outlives it.** This process becomes a *child subreaper* (Linux ``PR_SET_CHILD_SUBREAPER``):
  whatever the run started, even in a session of its own (workers, Ray's daemons, a browser), is
  re-parented here, not to init, when its parent dies. Every process of the run also carries
  ``SCRAPELAB_CONTAINED`` in its environment. When the command ends, every process found by either
  mark is named, then stopped (SIGTERM, then SIGKILL).
- **Its output cannot hold CI open.** The command writes into a pipe this process copies to its own
  output, so a straggler holding that pipe holds only ours, which is closed once the command ended.

Exit status: the command's (128 + N for a signal N), or 124 when the deadline stopped it.
Only the standard library: it runs before and without the project's virtual environment.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

MARK = "SCRAPELAB_CONTAINED"
PR_SET_CHILD_SUBREAPER = 36


def become_subreaper() -> bool:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _parent(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()
    return None if fields[0] == "Z" else int(fields[1])


def _marked(pid: int, token: str) -> bool:
    try:
        environ = Path(f"/proc/{pid}/environ").read_bytes()
    except OSError:
        return False
    return f"{MARK}={token}".encode() in environ.split(b"\0")


def _cmdline(pid: int) -> str:
    try:
        text = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return "?"
    return text[:200] or "?"


def run_processes(token: str) -> list[int]:
    """Every live process of the run: our descendants (the subreaper keeps orphans among them) and
    every process carrying the run's mark."""
    me = os.getpid()
    parents: dict[int, int | None] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            parents[int(entry.name)] = _parent(int(entry.name))
    found = []
    for pid, parent in parents.items():
        if pid == me or parent is None:
            continue
        ancestor: int | None = parent
        seen = 0
        while ancestor not in (None, 0, 1, me) and seen < 64:
            ancestor = parents.get(ancestor)
            seen += 1
        if ancestor == me or _marked(pid, token):
            found.append(pid)
    return sorted(found)


def reap() -> None:
    with contextlib.suppress(ChildProcessError):
        while os.waitpid(-1, os.WNOHANG)[0] != 0:
            pass


def dump_stacks(pids: list[int]) -> None:
    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(spy).exists():
        print("contain: no py-spy to show where the run is stuck", flush=True)
        return
    for pid in pids:
        if "python" not in _cmdline(pid):
            continue
        print(f"contain: stacks of {pid}: {_cmdline(pid)}", flush=True)
        with contextlib.suppress(OSError, subprocess.SubprocessError):
            subprocess.run([spy, "dump", "--pid", str(pid)], timeout=30, check=False)


def stop_all(token: str, why: str) -> None:
    """SIGTERM to every process of the run, then SIGKILL to what is left, naming each."""
    left = run_processes(token)
    if not left:
        return
    print(f"contain: {len(left)} processes still running {why}:", flush=True)
    for pid in left:
        print(f"  {pid} {_cmdline(pid)}", flush=True)
    for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 10.0)):
        for pid in left:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, sig)
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline:
            reap()
            left = run_processes(token)
            if not left:
                return
            time.sleep(0.2)
    print(f"contain: could not stop {left}", flush=True)


def copy_output(source: int) -> None:
    out = sys.stdout.buffer
    while True:
        try:
            chunk = os.read(source, 65536)
        except OSError:
            return
        if not chunk:
            return
        out.write(chunk)
        out.flush()


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--deadline", type=float, default=3600.0, help="seconds before SIGINT (default 3600)")
    parser.add_argument("--grace", type=float, default=180.0, help="seconds from SIGINT to SIGKILL (default 180)")
    parser.add_argument("command", nargs=argparse.REMAINDER)
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("no command given")
    token = uuid.uuid4().hex
    if not become_subreaper():
        print("contain: not a subreaper here; stragglers are found by their environment only", flush=True)
    read_end, write_end = os.pipe()
    process = subprocess.Popen(
        command, stdin=subprocess.DEVNULL, stdout=write_end, stderr=write_end, env={**os.environ, MARK: token}
    )
    os.close(write_end)
    copier = threading.Thread(target=copy_output, args=(read_end,), daemon=True)
    copier.start()
    started = time.monotonic()
    timed_out = False
    while process.poll() is None:
        if not timed_out and time.monotonic() - started > args.deadline:
            timed_out = True
            print(f"\ncontain: {args.deadline:.0f} s passed: the run is stopped", flush=True)
            dump_stacks(run_processes(token))
            process.send_signal(signal.SIGINT)
        if timed_out and time.monotonic() - started > args.deadline + args.grace:
            print(f"contain: still running {args.grace:.0f} s after SIGINT: killed", flush=True)
            process.kill()
        time.sleep(0.5)
        reap_others(process.pid)
    copier.join(timeout=10)  # what the command printed last; a straggler holding the pipe is not waited for
    stop_all(token, f"after the command ended ({time.monotonic() - started:.0f} s)")
    os.close(read_end)
    code = process.returncode
    how = f"killed by signal {-code}" if code < 0 else f"exit status {code}"
    print(f"contain: the command ended ({how}) after {time.monotonic() - started:.0f} s", flush=True)
    if timed_out:
        return 124
    return code if code >= 0 else 128 - code


def reap_others(child: int) -> None:
    """Collect orphans re-parented to us (never the command itself: Popen waits for it)."""
    for pid in run_processes_cached():
        if pid == child:
            continue
        with contextlib.suppress(ChildProcessError, OSError):
            os.waitpid(pid, os.WNOHANG)


def run_processes_cached() -> list[int]:
    """Our direct children (orphans land here): cheap enough to call every half second."""
    me = str(os.getpid())
    try:
        children = Path(f"/proc/{me}/task/{me}/children").read_text().split()
    except OSError:
        return []
    return [int(pid) for pid in children]


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
