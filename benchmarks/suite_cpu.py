"""Where the test suite's CPU goes: a command (the suite) run while every process is sampled, its CPU
seconds summed by kind of process (the test process itself, Chromium, job workers, training seeds,
Ray's daemons, ...), beside the machine's busy and idle core-seconds over the same time.

    python benchmarks/suite_cpu.py -- .venv/bin/python -m pytest -q -p no:cacheprovider

It answers "is the suite CPU-bound, and on what": with idle core-seconds left, more workers help;
without, only less work does. Processes are sampled every 0.5 s from /proc (one that lives less than
that is missed: the figures are a lower bound). Linux only.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

HZ = os.sysconf("SC_CLK_TCK")
# (kind, a piece of the command line that names it), first match wins.
KINDS = [
    ("chromium", "chrom"),
    ("ray: raylet", "raylet"),
    ("ray: gcs_server", "gcs_server"),
    ("ray: dashboard", "dashboard"),
    ("ray: worker", "default_worker"),
    ("ray: other", "ray"),
    ("job worker", "server.worker"),
    ("telemetry child", "workflows.telemetry"),
    ("replay", "replay"),
    ("training seed", " train "),
    ("franky-sim rig", "franky"),
    ("test process (pytest)", "pytest"),
    ("pytest-xdist worker", "exec(eval(sys.stdin"),
    ("scrapelab serve", "scrapelab"),
    ("node (eslint, ...)", "node"),
    ("other python", "python"),
]


def kind_of(cmdline: list[str]) -> str:
    # The program by its name alone: a path (the checkout's .venv/bin/python) names no kind.
    program = cmdline[0].rsplit("/", 1)[-1] if cmdline else ""
    text = " " + " ".join([program, *cmdline[1:]]) + " "
    for kind, piece in KINDS:
        if piece in text:
            return kind
    return (cmdline[0].rsplit("/", 1)[-1] if cmdline and cmdline[0] else "?")[:30]


def machine_ticks() -> tuple[int, int]:
    """(busy, idle) clock ticks of every core since boot."""
    with open("/proc/stat") as stat:
        values = [int(v) for v in stat.readline().split()[1:]]
    idle = values[3] + values[4]
    return sum(values) - idle, idle


class Sampler:
    def __init__(self) -> None:
        self.seen: dict[tuple[str, str], list] = {}  # (pid, start time) -> [cpu s, kind]
        self.before: dict[tuple[str, str], float] = {}
        self.stop = threading.Event()

    def sample(self) -> None:
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            try:
                with open(f"/proc/{entry}/stat") as stat:
                    text = stat.read()
                rest = text[text.rindex(")") + 2 :].split()
                cpu, key = (int(rest[11]) + int(rest[12])) / HZ, (entry, rest[19])
                if key in self.seen:
                    self.seen[key][0] = cpu
                else:
                    with open(f"/proc/{entry}/cmdline", "rb") as raw:
                        cmdline = raw.read().decode(errors="replace").split("\0")
                    self.seen[key] = [cpu, kind_of(cmdline)]
            except (OSError, ValueError, IndexError):
                continue

    def run(self) -> None:
        while not self.stop.wait(0.5):
            self.sample()

    def by_kind(self) -> dict[str, float]:
        totals: dict[str, float] = {}
        for key, (cpu, kind) in self.seen.items():
            totals[kind] = totals.get(kind, 0.0) + cpu - self.before.get(key, 0.0)
        return dict(sorted(((k, round(v, 1)) for k, v in totals.items() if v >= 0.05), key=lambda kv: -kv[1]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("command", nargs=argparse.REMAINDER, help="the command to run, after --")
    args = parser.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("give the command to measure after --")
    sampler = Sampler()
    sampler.sample()
    sampler.before = {key: cpu for key, (cpu, _) in sampler.seen.items()}  # what ran before is not counted
    busy0, idle0 = machine_ticks()
    thread = threading.Thread(target=sampler.run, daemon=True)
    thread.start()
    begun = time.monotonic()
    code = subprocess.run(command).returncode
    wall = time.monotonic() - begun
    sampler.stop.set()
    thread.join()
    sampler.sample()
    busy1, idle1 = machine_ticks()
    report = {
        "command": " ".join(command),
        "exit_code": code,
        "wall_s": round(wall, 1),
        "cores": os.cpu_count(),
        "machine_busy_core_s": round((busy1 - busy0) / HZ, 1),
        "machine_idle_core_s": round((idle1 - idle0) / HZ, 1),
        "cpu_s_by_kind": sampler.by_kind(),
    }
    print(json.dumps(report, indent=2), file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
