"""What a job pays for running on Ray: submit -> running -> worker started -> first message -> ended,
for a short scripted scraping run, on the Ray executor against the local one.

    .venv/bin/python benchmarks/ray_overhead.py --rounds 10

Starts a Ray cluster on loopback (server/jobs/ray_loopback.py: a head and a second node, each in a
temporary directory of its own) and two services (``scrapelab serve``, SQLite, temporary data
directories, no viewers): one with ``SCRAPELAB_EXECUTOR=local``, one with ``SCRAPELAB_EXECUTOR=ray``.
Each round submits ``{"policy": "scripted", "regions": 1, "passes": 1}`` to each in turn (the
order alternates), one job at a time, follows its live stream and times, from just before the
``POST``: its claim (the ``running`` state event), its ``worker_started`` event (the Ray actor
placed and the worker's process launched), its first message on the stream, and its end (the
terminal state on the stream) and its worker's exit (``worker_exited``: on Ray, the job's files
are back in the service's directory by then). A warm-up job per service is not counted; medians
(min-max) of the rounds are printed as JSON.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
from job_start import TERMINAL, TOKEN, Service, event_time, sse_events

from server.jobs.ray_loopback import LoopbackCluster

JOB = {"kind": "scrape", "params": {"policy": "scripted", "regions": 1, "passes": 1}}


def one_job(client: httpx.Client, timeout: float) -> dict[str, float]:
    submitted, start = time.time(), time.perf_counter()
    response = client.post("/api/jobs", json=JOB)
    response.raise_for_status()
    job_id = response.json()["id"]
    seen: dict[str, float] = {}
    with client.stream("GET", f"/api/jobs/{job_id}/stream", timeout=timeout) as stream:
        for name, data in sse_events(stream):
            now = time.perf_counter() - start
            if name != "job":
                seen.setdefault("first_message_s", now)
            elif data["job"]["state"] in TERMINAL:
                if data["job"]["state"] != "succeeded":
                    raise SystemExit(f"job {job_id} {data['job']['state']}: {data['job']['exit_reason']}")
                seen["ended_s"] = now
                break
    deadline = time.monotonic() + timeout
    while True:
        events = client.get(f"/api/jobs/{job_id}/events").json()
        exited = next((e for e in events if e["kind"] == "worker_exited"), None)
        if exited is not None or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    claimed = next(e for e in events if e["kind"] == "state" and e["data"].get("to") == "running")
    started = next(e for e in events if e["kind"] == "worker_started")

    def since(event: dict[str, Any] | None) -> float:
        moment = event_time(event)
        return float("nan") if moment is None else moment - submitted

    return {"running_s": since(claimed), "worker_started_s": since(started), **seen, "worker_exited_s": since(exited)}


def summary(samples: list[dict[str, float]]) -> dict[str, str]:
    return {
        key: f"{statistics.median(s[key] for s in samples):.3f} "
        f"({min(s[key] for s in samples):.3f}-{max(s[key] for s in samples):.3f})"
        for key in samples[0]
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--timeout", type=float, default=180.0, help="seconds a job may take")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="ray-overhead-"))
    cluster = LoopbackCluster()
    started = time.perf_counter()
    cluster.start({"second": []})
    cluster_start_s = time.perf_counter() - started
    services: dict[str, Service] = {}
    try:
        for name in ("local", "ray"):
            (root / name).mkdir()
            service = Service(root / name / "data", viewers=False)
            service.env.update(
                {
                    "SCRAPELAB_EXECUTOR": name,
                    "SCRAPELAB_RAY_ADDRESS": cluster.address,
                    "SCRAPELAB_RAY_AUTH_TOKEN": cluster.token,
                }
            )
            service.log = root / name / "service.log"
            service.start()
            services[name] = service
        clients = {
            name: httpx.Client(base_url=s.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30)
            for name, s in services.items()
        }
        for client in clients.values():
            one_job(client, args.timeout)  # warm-up: the file cache, bytecode, the Ray driver and workers
        samples: dict[str, list[dict[str, float]]] = {name: [] for name in services}
        for round_ in range(args.rounds):
            order = ["local", "ray"] if round_ % 2 == 0 else ["ray", "local"]
            for name in order:
                samples[name].append(one_job(clients[name], args.timeout))
        print(
            json.dumps(
                {
                    "machine": f"{platform.machine()}, {platform.python_version()}",
                    "rounds": args.rounds,
                    "cluster_start_s": round(cluster_start_s, 1),
                    **{name: summary(found) for name, found in samples.items()},
                },
                indent=2,
            )
        )
    finally:
        for service in services.values():
            service.stop()
        cluster.stop()


if __name__ == "__main__":
    main()
