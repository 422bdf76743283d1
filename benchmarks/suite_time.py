"""How long the test suite takes, tier by tier, from a fresh clone: what a change costs here.

    python benchmarks/suite_time.py                      # the fast tier, then everything
    python benchmarks/suite_time.py --tiers fast --busy 2  # with two busy loops beside it
    python benchmarks/suite_time.py --tiers all --workers 2  # on two pytest-xdist workers

Clones HEAD into a temporary directory, runs ``scripts/bootstrap test`` there (a fresh ``.venv``;
pip's cache makes it minutes), then each tier serially under ``scripts/contain.py`` (a deadline, and
nothing left running). Prints one line per tier: wall time, pytest's summary, the load average
beside it; and the fast tier's time as a fraction of the whole suite's, measured in the same run
(the machine is noisy: compare ratios). ``--busy N`` starts N ``yes > /dev/null`` loops for the
duration, as the issue's "busy machine" asks.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TIERS = {"fast": ["-m", "fast"], "all": []}
# pytest's last line, with or without -q's "=" decoration: "422 passed, 159 deselected in 295.89s"
SUMMARY = re.compile(r"^=*\s*(\d+ (?:passed|failed|errors?)\b.*?) in [\d.]+s", re.MULTILINE)


def run_tier(clone: Path, tier: str, deadline: float, workers: int = 0) -> tuple[float, str, int]:
    command = [
        sys.executable,
        str(clone / "scripts" / "contain.py"),
        "--deadline",
        str(int(deadline)),
        "--grace",
        "120",
        "--",
        str(clone / ".venv" / "bin" / "python"),
        "-m",
        "pytest",
        "-q",
        "-p",
        "no:cacheprovider",
        *TIERS[tier],
        *(["-n", str(workers)] if workers else []),
    ]
    begun = time.monotonic()
    done = subprocess.run(command, cwd=clone, capture_output=True, text=True)
    took = time.monotonic() - begun
    (clone / f"pytest-{tier}.log").write_text(done.stdout + done.stderr)
    found = SUMMARY.findall(done.stdout)
    for line in done.stdout.splitlines():  # -ra's short summary: which tests failed, and why
        if line.startswith(("FAILED ", "ERROR ")):
            print(f"  {tier}: {line[:300]}", flush=True)
    return took, (found[-1] if found else f"no summary (exit {done.returncode})"), done.returncode


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tiers", default="fast,all", help="comma-separated, of: " + ", ".join(TIERS))
    parser.add_argument("--busy", type=int, default=0, help="busy loops (yes > /dev/null) beside the runs")
    parser.add_argument("--deadline", type=float, default=3600, help="seconds a tier may take")
    parser.add_argument("--keep", action="store_true", help="keep the clone (its pytest-<tier>.log files)")
    parser.add_argument("--workers", type=int, default=0, help="pytest-xdist workers (-n N); 0: serial, as CI")
    args = parser.parse_args()
    tiers = [t for t in args.tiers.split(",") if t]
    unknown = [t for t in tiers if t not in TIERS]
    if unknown:
        parser.error(f"unknown tier(s) {unknown}: choose from {', '.join(TIERS)}")

    where = Path(tempfile.mkdtemp(prefix="scrapelab-suite-"))
    clone = where / "scrapelab"
    subprocess.run(["git", "clone", "--quiet", str(ROOT), str(clone)], check=True)
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=clone, capture_output=True, text=True)
    print(
        f"commit {head.stdout.strip()}, {os.cpu_count()} cores, busy loops: {args.busy}, "
        f"workers: {args.workers or 'serial'}",
        flush=True,
    )
    begun = time.monotonic()
    subprocess.run(["./scripts/bootstrap", "test"], cwd=clone, check=True, capture_output=True)
    print(f"bootstrap: {time.monotonic() - begun:.0f} s", flush=True)

    busy = [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(args.busy)]
    times: dict[str, float] = {}
    failed = False
    try:
        for tier in tiers:
            took, summary, code = run_tier(clone, tier, args.deadline, args.workers)
            times[tier] = took
            failed |= code != 0
            load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
            print(f"{tier}: {took / 60:.1f} min ({took:.0f} s): {summary}; load after {load}", flush=True)
    finally:
        for loop in busy:
            loop.kill()
            loop.wait()
    if "fast" in times and "all" in times:
        print(f"fast tier / whole suite: {times['fast'] / times['all']:.2f}")
    if args.keep or failed:  # a failed tier's log is what says why: never thrown away
        print(f"clone kept: {clone} (its pytest-<tier>.log files)")
    else:
        subprocess.run(["rm", "-rf", str(where)], check=False)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
