"""Control steps per second of a scraping run with telemetry off, and with both streams on.

"On" is what a supervised job has: a Rerun recording written to a file and streamed to a local
Rerun gRPC server (another process, as the service runs one), and a live viser view; both hosted
either on threads of the run's process (``thread``) or each in a child process
(``process``, :class:`workflows.telemetry.subprocess_host.SubprocessConsumer`). The two are
timed in the same process run, in rounds of off, on, on, off (this machine is shared and noisy: its
speed drifts by a quarter within minutes; a drift within a round cancels), and the ratio of the
means is taken per round; the median over rounds is reported, with the quartiles. The rate is the run's own
(``control_steps / duration_s`` of its summary): set-up and closing of the telemetry are reported
apart, as are frames written and dropped (a frame the recorder could not keep up with is dropped,
never waited for).

    python benchmarks/telemetry_overhead.py --rounds 8 [--regions 24 --passes 5] [--hosting job process thread]

The default run is the paper's whole procedure (24 regions x 5 passes, about 6,000 control steps).
``job`` is what the service's jobs run (workflows/telemetry/job.py): every frame to the file, a
preview of at most 30 frames a second to the live stream and view, each in its own child process.
``process`` sends every frame to the file+stream recorder and to the view, in child processes;
``thread`` hosts both on threads of the run's own process (for comparison: that costs the run the
interpreter lock at every wake-up of the threads).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from server.telemetry import free_port
from workflows.protocols import fan_out
from workflows.scraping.params import ScrapeParams
from workflows.scraping.runner import run_scrape
from workflows.telemetry import RerunRecorder, ViserView
from workflows.telemetry.job import run_telemetry
from workflows.telemetry.scene import ScrapeScene
from workflows.telemetry.subprocess_host import RECORDER, VIEW, SubprocessConsumer

_GRPC_SERVER = """
import sys, time
import rerun as rr
hub = rr.RecordingStream("scrapelab-service")
hub.serve_grpc(grpc_port=int(sys.argv[1]))
print("ready", flush=True)
sys.stdin.read()  # until the benchmark closes the pipe
"""


def start_grpc_server() -> tuple[subprocess.Popen[str], str]:
    port = free_port()
    server = subprocess.Popen(
        [sys.executable, "-c", _GRPC_SERVER, str(port)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    assert server.stdout is not None and server.stdout.readline().strip() == "ready", "the gRPC server did not start"
    return server, f"rerun+http://127.0.0.1:{port}/proxy"


def run_off(params: ScrapeParams) -> dict[str, Any]:
    summary = run_scrape(params)
    return {"steps_per_s": summary["control_steps"] / summary["duration_s"], "steps": summary["control_steps"]}


def run_as_job(params: ScrapeParams, out: Path, grpc_url: str) -> dict[str, Any]:
    """What a job of the service runs (workflows/telemetry/job.py): every frame to the file, a
    preview of at most 30 frames a second to the live Rerun stream and the viser view."""
    os.environ.update(SCRAPELAB_RERUN_GRPC=grpc_url, SCRAPELAB_VISER_PORT=str(free_port()))
    start = time.perf_counter()
    with run_telemetry(ScrapeScene.for_run(params), out, name="benchmark") as sink:
        setup = time.perf_counter() - start  # the run starts at once, as in a job's worker
        summary = run_scrape(params, telemetry=sink)
        start = time.perf_counter()
    return {
        "steps_per_s": summary["control_steps"] / summary["duration_s"],
        "steps": summary["control_steps"],
        "setup_s": setup,
        "close_s": time.perf_counter() - start,
        "rrd_bytes": (out / "recording.rrd").stat().st_size,
    }


def run_on(params: ScrapeParams, out: Path, grpc_url: str, hosting: str) -> dict[str, Any]:
    if hosting == "job":
        return run_as_job(params, out, grpc_url)
    start = time.perf_counter()
    recorder: Any
    view: Any
    if hosting == "process":
        scene = ScrapeScene.for_run(params)
        recorder = SubprocessConsumer(RECORDER, out / "recording.rrd", scene=scene, grpc_url=grpc_url)
        view = SubprocessConsumer(VIEW, scene, port=free_port())
    else:
        scene = ScrapeScene.for_run(params)
        recorder = RerunRecorder(out / "recording.rrd", scene=scene, grpc_url=grpc_url)
        view = ViserView(scene, port=free_port())
    setup = time.perf_counter() - start
    summary = run_scrape(params, telemetry=fan_out([recorder.sink, view.sink]))
    start = time.perf_counter()
    recorder.close()
    view.close()
    close = time.perf_counter() - start
    if hosting == "process":
        rec_info, view_info = recorder.info, view.info
        written, drawn = rec_info["frames_written"], view_info["frames_shown"]
        dropped = recorder.dropped_total + sum(rec_info["dropped"].values())
    else:
        written, drawn, dropped = recorder.frames_written, view.frames_shown, recorder.dropped_total
    return {
        "steps_per_s": summary["control_steps"] / summary["duration_s"],
        "steps": summary["control_steps"],
        "setup_s": setup,
        "close_s": close,
        "frames_recorded": written,
        "dropped_recorder": dropped,
        "frames_drawn": drawn,
        "worker_cpu_s": recorder.busy_s + view.busy_s,  # in the run's process (threads, or batching into pipes)
        "rrd_bytes": (out / "recording.rrd").stat().st_size,
    }


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    ratios = [r["ratio"] for r in rows]
    return {
        "on_steps_per_s": round(statistics.median(r["on"]["steps_per_s"] for r in rows), 1),
        "on_over_off": round(statistics.median(ratios), 3),
        "on_over_off_quartiles": [round(q, 3) for q in statistics.quantiles(ratios, n=4)[::2]],
        "ratio_per_round": [round(x, 3) for x in ratios],
        "telemetry_setup_s": round(statistics.median(r["on"]["setup_s"] for r in rows), 2),
        "telemetry_close_s": round(statistics.median(r["on"]["close_s"] for r in rows), 2),
        **(
            {
                "cpu_s_in_run_process_per_run": round(statistics.median(r["on"]["worker_cpu_s"] for r in rows), 3),
                "frames_recorded_per_run": sorted({r["on"]["frames_recorded"] for r in rows}),
                "frames_dropped_total": sum(r["on"]["dropped_recorder"] for r in rows),
                "viser_frames_drawn_per_run": [r["on"]["frames_drawn"] for r in rows],
            }
            if "worker_cpu_s" in rows[0]["on"]
            else {}
        ),
        "rrd_mib": round(rows[-1]["on"]["rrd_bytes"] / 2**20, 2),
    }


def cpu_steal_s() -> float:
    """CPU time the hypervisor gave to other guests (the ``steal`` column of /proc/stat): where it
    grows during a run, the machine was not quiet and the rounds are noisy."""
    with open("/proc/stat") as stat:
        fields = stat.readline().split()
    return int(fields[8]) / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else 0.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--regions", type=int, default=24)
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--policy", default="scripted", help="'scripted', 'default' (shipped TQC) or a policy path")
    parser.add_argument("--hosting", nargs="+", choices=["thread", "process", "job"], default=["job"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    params = ScrapeParams(policy=args.policy, regions=args.regions, passes=args.passes)
    server, grpc_url = start_grpc_server()
    steal, began = cpu_steal_s(), time.perf_counter()
    rows: dict[str, list[dict[str, Any]]] = {hosting: [] for hosting in args.hosting}
    offs: list[dict[str, Any]] = []
    try:
        run_off(params)  # warm-up: imports, policy load, URDF cache
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(args.rounds):
                for hosting in args.hosting:
                    # off, on, on, off: a drift of the machine's speed within the round cancels
                    before = run_off(params)
                    ons = [run_on(params, Path(tmp) / f"{hosting}{i}{half}", grpc_url, hosting) for half in "ab"]
                    after = run_off(params)
                    off = {**after, "steps_per_s": statistics.mean([before["steps_per_s"], after["steps_per_s"]])}
                    on = {**ons[-1], "steps_per_s": statistics.mean(o["steps_per_s"] for o in ons)}
                    offs.append(off)
                    rows[hosting].append({"off": off, "on": on, "ratio": on["steps_per_s"] / off["steps_per_s"]})
    finally:
        assert server.stdin is not None
        server.stdin.close()
        server.wait(timeout=30)
    report: dict[str, Any] = {
        "machine": f"{platform.machine()} Python {platform.python_version()}",
        "cores_allowed": len(os.sched_getaffinity(0)),
        "cpu_steal_share": round((cpu_steal_s() - steal) / (time.perf_counter() - began) / (os.cpu_count() or 1), 3),
        "policy": args.policy,
        "regions": args.regions,
        "passes": args.passes,
        "rounds": args.rounds,
        "control_steps_per_run": offs[-1]["steps"],
        "off_steps_per_s": round(statistics.median(o["steps_per_s"] for o in offs), 1),
        **{hosting: summarise(hosting_rows) for hosting, hosting_rows in rows.items()},
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
