"""Latency of ``GET /api/jobs`` and ``GET /api/jobs/{id}`` under a fixed request rate, while two jobs run.

Starts the service (``scrapelab serve``, SQLite, a temporary data directory) and drives it from a
second process on loopback with an open-loop load generator (requests leave on a fixed schedule,
whether or not earlier ones have returned, so a slow server cannot hide its queueing). Two phases in
the same run: the reference, the same load on the idle service, then the load while a training job
and a scraping run use the cores. Reports p50/p95/p99/max per phase and the ratio of p99s.

    .venv/bin/python benchmarks/api_latency.py --rate 200 --seconds 20
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from typing import Any

import httpx
import numpy as np

from server.telemetry import free_port

TOKEN = "bench-operator-token"


async def load(base: str, paths: list[str], rate: float, seconds: float) -> dict[str, Any]:
    """Open loop: request i leaves at i / rate seconds; latency counts from its scheduled time."""
    latencies: list[float] = []
    errors = 0
    limits = httpx.Limits(max_connections=256, max_keepalive_connections=256)
    async with httpx.AsyncClient(base_url=base, limits=limits, timeout=10.0) as client:

        async def one(path: str, due: float) -> None:
            nonlocal errors
            try:
                response = await client.get(path)
                if response.status_code != 200:
                    errors += 1
            except httpx.HTTPError:
                errors += 1
            latencies.append(time.perf_counter() - due)

        start = time.perf_counter() + 0.2
        tasks = []
        total = int(rate * seconds)
        for i in range(total):
            due = start + i / rate
            delay = due - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            tasks.append(asyncio.create_task(one(paths[i % len(paths)], due)))
        await asyncio.gather(*tasks)
        elapsed = time.perf_counter() - start
    ms = np.array(latencies) * 1000
    return {
        "requests": total,
        "achieved_rate": round(total / elapsed, 1),
        "errors": errors,
        "p50_ms": round(float(np.percentile(ms, 50)), 2),
        "p95_ms": round(float(np.percentile(ms, 95)), 2),
        "p99_ms": round(float(np.percentile(ms, 99)), 2),
        "max_ms": round(float(ms.max()), 2),
    }


def submit(client: httpx.Client, kind: str, params: dict[str, Any]) -> str:
    response = client.post("/api/jobs", json={"kind": kind, "params": params})
    response.raise_for_status()
    return str(response.json()["id"])


def wait_running(client: httpx.Client, job_id: str, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/api/jobs/{job_id}").json()
        if job["state"] == "running" and job["progress"]:
            return
        time.sleep(0.2)
    raise RuntimeError(f"job {job_id} did not start: {job['state']} {job['exit_reason']}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rate", type=float, default=200.0, help="requests per second")
    parser.add_argument("--seconds", type=float, default=20.0, help="per phase")
    parser.add_argument("--history", type=int, default=20, help="finished jobs in the database beforehand")
    args = parser.parse_args()
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as data:
        env = {**os.environ, "SCRAPELAB_API_TOKENS": f"operator:{TOKEN}:bench", "SCRAPELAB_DATA_DIR": data}
        server = subprocess.Popen(
            [sys.executable, "-m", "scrapelab.cli", "serve", "--port", str(port)],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        client = httpx.Client(base_url=base, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30)
        try:
            for _ in range(300):
                try:
                    if client.get("/api/health").status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.1)
            # A realistic history: finished scraping runs with their events.
            done = [
                submit(client, "scrape", {"policy": "scripted", "regions": 1, "passes": 1}) for _ in range(args.history)
            ]
            while client.get("/api/jobs", params={"state": "succeeded", "limit": 1}).json()["count"] < args.history:
                time.sleep(0.5)
            paths = ["/api/jobs", f"/api/jobs/{done[0]}"]
            idle = asyncio.run(load(base, paths, args.rate, args.seconds))
            print(f"idle: {idle}", file=sys.stderr, flush=True)

            train = submit(client, "train", {"preset": "cpu", "steps": 1_000_000, "eval": {"every": 50_000}})
            scrape = submit(client, "scrape", {"policy": "default", "regions": 96, "passes": 20})
            wait_running(client, train)
            wait_running(client, scrape)
            busy = asyncio.run(
                load(base, [*paths, f"/api/jobs/{train}", f"/api/jobs/{scrape}"], args.rate, args.seconds)
            )
            records = [client.get(f"/api/jobs/{j}").json() for j in (train, scrape)]
            running = {
                "states": [r["state"] for r in records],
                "train_steps_per_s": records[0]["progress"].get("steps_per_s"),
                "scrape_region": records[1]["progress"].get("region"),
            }
            for job in (train, scrape):
                client.post(f"/api/jobs/{job}/abort")
        finally:
            client.close()
            time.sleep(3)
            server.terminate()
            server.wait(timeout=30)
    report = {
        "machine": f"{platform.machine()} Python {platform.python_version()}, {os.cpu_count()} cores",
        "rate": args.rate,
        "seconds_per_phase": args.seconds,
        "jobs_in_database": args.history + 2,
        "idle_service": idle,
        "two_jobs_running": {**busy, "jobs_at_end": running},
        "p99_ratio_busy_vs_idle": round(busy["p99_ms"] / idle["p99_ms"], 2),
        "aim_p99_under_20_ms": busy["p99_ms"] < 20.0,
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
