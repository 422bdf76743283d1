"""Start-up cost of the web process: ``import server.app`` in a fresh interpreter, against the floor.

The floor is a bare ``python -c pass`` timed in the same rounds (interleaved: this machine is shared
and its speed drifts), so the difference is what importing the service costs. Also reports which of
the heavy packages (torch, stable-baselines3, sb3-contrib, pybullet, gymnasium) the import loaded:
the web process should load none of them.

    .venv/bin/python benchmarks/import_time.py --rounds 15
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ("torch", "stable_baselines3", "sb3_contrib", "pybullet", "gymnasium")
LOADED = (
    "import json, sys, server.app; "
    f"print(json.dumps(sorted({{name.split('.')[0] for name in sys.modules}} & {set(HEAVY)!r})))"
)


def wall_s(code: str) -> float:
    """Seconds from starting a fresh interpreter that runs ``code`` to its exit."""
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=False)
    elapsed = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"python -c {code!r} failed:\n{done.stderr}")
    return elapsed


def quartiles(values: list[float]) -> list[float]:
    q1, _, q3 = statistics.quantiles(values, n=4)
    return [round(q1, 3), round(q3, 3)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15, help="interleaved rounds (floor, then the import)")
    args = parser.parse_args()

    wall_s("import server.app")  # warm the file cache and write the bytecode first
    floor, service = [], []
    for _ in range(args.rounds):
        floor.append(wall_s("pass"))
        service.append(wall_s("import server.app"))
    loaded = subprocess.run([sys.executable, "-c", LOADED], cwd=ROOT, check=True, capture_output=True, text=True).stdout
    floor_s, service_s = statistics.median(floor), statistics.median(service)
    print(
        json.dumps(
            {
                "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}",
                "load_average": [round(x, 2) for x in os.getloadavg()],
                "rounds": args.rounds,
                "floor_s": round(floor_s, 3),
                "floor_quartiles_s": quartiles(floor),
                "import_server_app_s": round(service_s, 3),
                "import_quartiles_s": quartiles(service),
                "import_minus_floor_s": round(service_s - floor_s, 3),
                "import_over_floor": round(service_s / floor_s, 2),
                "heavy_packages_loaded": json.loads(loaded),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
