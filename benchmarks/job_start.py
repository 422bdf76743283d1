"""Job-start latency: submit a scraping job, then the first telemetry frame on its live stream.

    .venv/bin/python benchmarks/job_start.py --rounds 10

Starts the service as an operator runs it (``scrapelab serve``, SQLite, a temporary data directory,
the Rerun viewer on ports of its own and the viser 3D view: ``--no-viewers`` turns both off) and,
one job at a time on the otherwise idle service, submits a scripted scraping run
(``{"policy": "scripted", "regions": 1, "passes": 1}``), follows ``GET /api/jobs/{id}/stream`` and
times the arrival of its first ``telemetry`` event from just before the ``POST``. A warm-up job
(not counted) fills the file cache and writes the bytecode first.

In each round, before the job, a bare ``python -c pass`` is timed: the floor, the cost of starting
any Python process on this machine at that moment (it is shared, and its speed drifts). The
ratio is taken per round; medians (and min/max) of the rounds are reported.

The breakdown, all from the submit, uses the job's own records (wall-clock on this machine): its
``running`` state event (the supervisor claimed it), its ``worker_started`` event (the worker's
process was launched), the first message of ``messages.jsonl`` (the worker is up and the run has
started) and the first telemetry frame written there (the simulation is built and took its first
control step); the stream's arrivals say what the supervisor's reading and forwarding add.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parent.parent
TOKEN = "bench-operator-token"
JOB = {"kind": "scrape", "params": {"policy": "scripted", "regions": 1, "passes": 1}}
TERMINAL = {"succeeded", "failed", "aborted"}


def free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Service:
    """``scrapelab serve`` on loopback with an operator token; its output in ``service.log``."""

    def __init__(self, data_dir: Path, viewers: bool) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = data_dir.parent / "service.log"
        self.env = {
            **os.environ,
            "SCRAPELAB_DATA_DIR": str(data_dir),
            "SCRAPELAB_PORT": str(self.port),
            "SCRAPELAB_API_TOKENS": f"operator:{TOKEN}:bench",
            "SCRAPELAB_RERUN_VIEWER": str(viewers).lower(),
            "SCRAPELAB_RERUN_GRPC_PORT": str(free_port()),
            "SCRAPELAB_RERUN_WEB_PORT": str(free_port()),
            "SCRAPELAB_VISER_VIEW": str(viewers).lower(),
        }
        self.process: subprocess.Popen[bytes] | None = None

    def start(self, timeout: float = 90.0) -> None:
        scrapelab = Path(sys.executable).with_name("scrapelab")
        with open(self.log, "ab") as log:
            self.process = subprocess.Popen(
                [str(scrapelab), "serve"], env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise SystemExit(f"the service exited: see {self.log}")
            try:
                if httpx.get(f"{self.url}/api/health", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise SystemExit(f"the service did not start within {timeout:.0f} s: see {self.log}")

    def stop(self) -> None:
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait()


def floor_s() -> float:
    """Seconds from starting a bare interpreter (``python -c pass``) to its exit."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], cwd=ROOT, check=True)
    return time.perf_counter() - start


def sse_events(response: httpx.Response) -> Iterator[tuple[str, Any]]:
    """(event name, data) of a server-sent event stream, as they arrive."""
    name, data = "message", list[str]()
    for line in response.iter_lines():
        if not line:
            if data:
                yield name, json.loads("\n".join(data))
            name, data = "message", []
        elif line.startswith("event:"):
            name = line[6:].strip()
        elif line.startswith("data:"):
            data.append(line[5:].strip())


def one_job(client: httpx.Client, timeout: float) -> dict[str, Any]:
    """Submit the job, follow its stream to the first telemetry frame, then let it end."""
    submitted_wall, start = time.time(), time.perf_counter()
    response = client.post("/api/jobs", json=JOB)
    response.raise_for_status()
    job = response.json()
    first: dict[str, float] = {}
    with client.stream("GET", f"/api/jobs/{job['id']}/stream", timeout=timeout) as stream:
        for name, data in sse_events(stream):
            now = time.perf_counter() - start
            if name != "job":
                first.setdefault("message", now)
            if name == "telemetry":
                first["telemetry"] = now
                break
            if name == "job" and data["job"]["state"] in TERMINAL:
                raise SystemExit(f"job {job['id']} ended ({data['job']['state_reason']}) before any telemetry")
    wait_ended(client, job["id"], timeout)
    return {"job": job, "submitted": submitted_wall, **{f"{k}_s": v for k, v in first.items()}}


def wait_ended(client: httpx.Client, job_id: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if client.get(f"/api/jobs/{job_id}").json()["state"] in TERMINAL:
            return
        time.sleep(0.2)
    raise SystemExit(f"job {job_id} did not end within {timeout:.0f} s")


def breakdown(client: httpx.Client, jobs_dir: Path, sample: dict[str, Any]) -> dict[str, float | None]:
    """Where the time went, from the job's records: claim, worker's first message, first frame written."""
    job_id, submitted = sample["job"]["id"], sample["submitted"]
    events = client.get(f"/api/jobs/{job_id}/events").json()
    claimed = next((e for e in events if e["kind"] == "state" and e["data"].get("to") == "running"), None)
    launched = next((e for e in events if e["kind"] == "worker_started"), None)
    messages = jobs_dir / job_id / "messages.jsonl"
    lines = [json.loads(line) for line in messages.read_text().splitlines() if line.strip()]
    first_t = lines[0]["t"] if lines else None
    first_telemetry_t = next((m["t"] for m in lines if m.get("type") == "telemetry"), None)

    def since(moment: float | None) -> float | None:
        return None if moment is None else round(moment - submitted, 3)

    return {
        "claimed_s": since(event_time(claimed)),
        "worker_launched_s": since(event_time(launched)),
        "first_message_written_s": since(first_t),
        "first_telemetry_written_s": since(first_telemetry_t),
        "first_message_on_stream_s": round(sample["message_s"], 3),
        "first_telemetry_on_stream_s": round(sample["telemetry_s"], 3),
    }


def event_time(event: dict[str, Any] | None) -> float | None:
    if event is None:
        return None
    moment = datetime.fromisoformat(event["created_at"])
    return (moment if moment.tzinfo else moment.replace(tzinfo=UTC)).timestamp()


def summary(values: list[float]) -> dict[str, float]:
    return {
        "median": round(statistics.median(values), 3),
        "min": round(min(values), 3),
        "max": round(max(values), 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--no-viewers", action="store_true", help="without the Rerun viewer and the viser view")
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds a job may take")
    parser.add_argument("--keep", action="store_true", help="keep the data directory (its path is printed)")
    args = parser.parse_args()

    base = Path(tempfile.mkdtemp(prefix="scrapelab-job-start-"))
    service = Service(base / "data", viewers=not args.no_viewers)
    service.start()
    rounds: list[dict[str, Any]] = []
    try:
        with httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30) as client:
            one_job(client, args.timeout)  # warm-up: file cache, bytecode, the viewers' first start
            for _ in range(args.rounds):
                floor = floor_s()
                sample = one_job(client, args.timeout)
                rounds.append({"floor_s": round(floor, 4), **breakdown(client, base / "data" / "jobs", sample)})
                print(json.dumps(rounds[-1]), file=sys.stderr)
    finally:
        service.stop()
    latency = [r["first_telemetry_on_stream_s"] for r in rounds]
    floors = [r["floor_s"] for r in rounds]
    ratios = [r["first_telemetry_on_stream_s"] / r["floor_s"] for r in rounds]
    stages = {
        key: summary([r[key] for r in rounds if r[key] is not None])
        for key in (
            "claimed_s",
            "worker_launched_s",
            "first_message_written_s",
            "first_message_on_stream_s",
            "first_telemetry_written_s",
        )
    }
    aim = max(2.0, 4 * statistics.median(floors))
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "viewers": not args.no_viewers,
        "rounds": args.rounds,
        "submit_to_first_telemetry_s": summary(latency),
        "floor_python_pass_s": summary(floors),
        "latency_over_floor": summary(ratios),
        "aim_s": round(aim, 3),
        "aim_met": statistics.median(latency) <= aim,
        "since_submit_s": stages,
    }
    print_table(result)
    print(json.dumps(result, indent=2))
    if args.keep:
        print(f"data directory: {base}", file=sys.stderr)
    else:
        import shutil

        shutil.rmtree(base, ignore_errors=True)


def print_table(result: dict[str, Any]) -> None:
    rows = [
        ("submit -> first telemetry on the stream", result["submit_to_first_telemetry_s"]),
        ("floor: python -c pass", result["floor_python_pass_s"]),
        ("  ... claimed by the supervisor", result["since_submit_s"]["claimed_s"]),
        ("  ... worker launched (Popen returned)", result["since_submit_s"]["worker_launched_s"]),
        ("  ... worker's first message written", result["since_submit_s"]["first_message_written_s"]),
        ("  ... first message on the stream", result["since_submit_s"]["first_message_on_stream_s"]),
        ("  ... first telemetry frame written", result["since_submit_s"]["first_telemetry_written_s"]),
    ]
    print(f"{'':44} {'median':>8} {'min':>8} {'max':>8}")
    for label, values in rows:
        print(f"{label:44} {values['median']:>7.3f}s {values['min']:>7.3f}s {values['max']:>7.3f}s")
    ratio = result["latency_over_floor"]
    print(f"{'latency / floor (per round)':44} {ratio['median']:>7.1f}x {ratio['min']:>7.1f}x {ratio['max']:>7.1f}x")
    verdict = "met" if result["aim_met"] else "NOT met"
    print(f"aim: <= {result['aim_s']:.2f} s (2 s or 4x the floor, whichever is larger): {verdict}")


if __name__ == "__main__":
    main()
