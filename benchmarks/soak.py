"""Soak test of the service: random submits, aborts, resets, worker kills and service restarts.

    .venv/bin/python benchmarks/soak.py --minutes 30 --seed 0
    .venv/bin/python benchmarks/soak.py --minutes 30 --seed 0 --rig --ray   # a robot, on a cluster

Runs ``scrapelab serve`` (its own data directory, the Rerun viewer on its own ports) and, for the
given time, does what operators and bad luck do, drawn from a seeded random generator: submit
scraping runs (some with a stuck scraper), evaluations and short trainings; abort; reset stuck runs;
SIGKILL workers; restart the service, gracefully or with SIGKILL. With ``--rig``, a franky-sim rig
is a robot of the service (``soak-rig``) and jobs run on it too, and the rig is killed now and then
(then started again on its address: the run on it asks for a person, and a reset reconnects it).
With ``--ray``, the service's executor is a Ray cluster on loopback (server/jobs/ray_loopback.py: a
head and a node, the rig's robot on the node with ``--rig``), and that node is killed now and then
(a new one joins). Then it stops the chaos, lets every job end (resetting or aborting what waits for
an operator), stops the service and checks:

- every job ended, exactly once (one terminal state event), and was launched at most once;
- no job ended with a wrong reason: a failed job names a cause the soak gave it (a killed worker,
  a lost node), an aborted one the operator, and none failed with no such cause;
- no process is left over: no worker, replay or Rerun process of this soak's directory or ports;
- the service's memory stays flat: resident size at the end of each life against its size a few
  minutes in (the first minutes load torch-free modules, caches and pools);
- the logs hold no supervisor error and no traceback.

It prints one JSON object (and writes it to --out); the exit code is 1 when a check failed.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx

TOKEN = "soak-operator-secret"
TERMINAL = {"succeeded", "failed", "aborted"}
JOBS: list[tuple[float, str, dict[str, Any]]] = [  # (weight, kind, params)
    (4, "scrape", {"policy": "scripted", "regions": 2, "passes": 1}),
    (2, "scrape", {"policy": "scripted", "regions": 2, "passes": 1, "faults": [{"region": 0, "pass": 0}]}),
    (1, "scrape", {"policy": "default", "regions": 3, "passes": 2}),
    (1, "evaluate", {"policy": "default", "episodes": 2}),
    (1, "train", {"algo": "sac", "preset": "cpu", "steps": 400, "eval": {"every": 200, "episodes": 1}}),
]
RIG = "soak-rig"
RIG_JOBS: list[tuple[float, str, dict[str, Any]]] = [  # --rig: one region of 24 on the rig, one pass
    (3, "scrape", {"robot": RIG, "policy": "scripted", "regions": 24, "passes": 1, "only_regions": [0, 1]}),
]
ACTIONS = {"submit": 5, "abort": 1.5, "reset": 2, "kill_worker": 1, "restart": 0.4, "crash": 0.4, "wait": 3}
RIG_ACTIONS = {"kill_rig": 0.3}
RAY_ACTIONS = {"kill_node": 0.2}
# --long-lives: restarts every few minutes instead of every half minute, for the memory check
LONG_LIVES = {**ACTIONS, "restart": 0.05, "crash": 0.05}
# ERROR lines of the service's log that a cause of the soak's explains (the operator is told the
# same in the job's record): a job's files lost with its node, a robot job with its node gone.
EXPLAINED_ERRORS = {
    "kill_node": ("could not be copied back from its node", "no node of the Ray cluster holds robot"),
}
# What a failed job's reason says when the soak gave it that cause (a job may have had several).
CAUSES = {
    "kill_worker": ("SIGKILL", "killed", "left no exit record", "no heartbeat"),
    "kill_node": ("node lost", "Ray", "no heartbeat", "SIGKILL", "left no exit record"),
    "kill_rig": ("robot unreachable", "unreachable", "connection"),
}


# The service looks for hosts left behind by ended jobs every 30 s and follows each until its worker
# exits, stopping one that lingers 30 s after its end (server/jobs/supervisor.py: HOST_SWEEP_S,
# LINGER_S and the kill grace); a host with no worker goes at once.
HOSTS_RELEASED_S = 180.0
LIST_HOSTS = """
import ray, sys
ray.init(address=sys.argv[1], log_to_driver=False, logging_level="ERROR")
for actor in ray.util.list_named_actors(all_namespaces=True):
    if actor["name"].startswith("scrapelab-job-"):
        print(actor["name"].removeprefix("scrapelab-job-"))
"""


def hosts_left(cluster: Any) -> list[str]:
    """The jobs with a host (a named actor) on the soak's cluster now."""
    done = subprocess.run(
        [sys.executable, "-c", LIST_HOSTS, cluster.address],
        env={**os.environ, **cluster.client_env},
        capture_output=True,
        text=True,
        timeout=120,
    )
    if done.returncode != 0:
        return [f"(could not list the cluster's actors: {done.stderr.strip().splitlines()[-1:]})"]
    return done.stdout.split()


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


class Service:
    def __init__(self, data_dir: Path, database_url: str | None, extra_env: dict[str, str] | None = None) -> None:
        self.data_dir = data_dir
        self.port, self.grpc_port, self.web_port = free_port(), free_port(), free_port()
        self.env = {
            **os.environ,
            "SCRAPELAB_DATA_DIR": str(data_dir),
            "SCRAPELAB_PORT": str(self.port),
            "SCRAPELAB_API_TOKENS": f"operator:{TOKEN}:soak",
            "SCRAPELAB_MAX_CONCURRENT_JOBS": "2",
            "SCRAPELAB_ABORT_GRACE_S": "5",
            "SCRAPELAB_KILL_GRACE_S": "3",
            "SCRAPELAB_HEARTBEAT_TIMEOUT_S": "30",
            "SCRAPELAB_RERUN_GRPC_PORT": str(self.grpc_port),
            "SCRAPELAB_RERUN_WEB_PORT": str(self.web_port),
            "SCRAPELAB_VISER_VIEW": "false",
            **({"SCRAPELAB_DATABASE_URL": database_url} if database_url else {}),
            **(extra_env or {}),
        }
        self.url = f"http://127.0.0.1:{self.port}"
        self.process: subprocess.Popen[bytes] | None = None
        self.lives: list[dict[str, Any]] = []

    def start(self) -> None:
        scrapelab = Path(sys.executable).with_name("scrapelab")
        with open(self.data_dir.parent / "service.log", "ab") as log:
            self.process = subprocess.Popen(
                [str(scrapelab), "serve"], env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{self.url}/api/health", timeout=2).status_code == 200:
                    self.lives.append({"pid": self.process.pid, "started": time.monotonic(), "rss": []})
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError("the service did not start: see service.log")

    def stop(self, crash: bool = False) -> None:
        assert self.process is not None
        if crash:
            self.process.kill()
        else:
            self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()

    def sample_memory(self) -> None:
        if self.process is not None and self.lives:
            life = self.lives[-1]
            rss = rss_kib(self.process.pid)
            if rss is not None:
                life["rss"].append((round(time.monotonic() - life["started"], 1), rss))


def request(client: httpx.Client, method: str, path: str, **kwargs: Any) -> httpx.Response | None:
    try:
        return client.request(method, path, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30, **kwargs)
    except httpx.HTTPError:
        return None


def all_jobs(client: httpx.Client) -> list[dict[str, Any]]:
    jobs: list[dict[str, Any]] = []
    while True:
        response = request(client, "GET", "/api/jobs", params={"limit": 1000, "offset": len(jobs)})
        if response is None or response.status_code != 200:
            raise RuntimeError(f"could not list jobs: {response and response.text}")
        page = response.json()
        jobs += page["items"]
        if len(jobs) >= page["count"] or not page["items"]:
            return jobs


def worker_pid(data_dir: Path, job_id: str) -> int | None:
    """The pid of a job's worker process on this machine (locally, or on a loopback Ray node)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().split(b"\0")
            state = (entry / "stat").read_text().rpartition(")")[2].split()[0]
        except OSError:
            continue
        if b"server.worker" in cmdline and state != "Z" and cmdline[-2:-1] and cmdline[-2].endswith(job_id.encode()):
            return int(entry.name)
    return _local_worker_pid(data_dir, job_id)


def _local_worker_pid(data_dir: Path, job_id: str) -> int | None:
    try:
        pid, _, start = (data_dir / "jobs" / job_id / "worker.id").read_text().strip().partition(":")
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()
    return int(pid) if fields[0] != "Z" and fields[19] == start else None


def leftovers(root: Path, ports: list[int]) -> list[str]:
    """Processes whose command line names this soak's directory or one of its ports."""
    found = []
    marks = [str(root), *(f"--port {p}" for p in ports), *(f"--web-viewer-port {p}" for p in ports)]
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if any(mark in cmdline for mark in marks):
            found.append(f"{entry.name}: {cmdline[:160]}")
    return found


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--database-url", default=None, help="default: SQLite in the soak's data directory")
    parser.add_argument("--max-unfinished", type=int, default=6, help="submit only while fewer jobs are unfinished")
    parser.add_argument("--long-lives", action="store_true", help="restart rarely: lives long enough for memory")
    parser.add_argument("--rig", action="store_true", help="a franky-sim rig as a robot, killed now and then")
    parser.add_argument("--ray", action="store_true", help="jobs on a loopback Ray cluster, a node killed now and then")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    actions = dict(LONG_LIVES if args.long_lives else ACTIONS)
    job_kinds = list(JOBS)
    root = Path(tempfile.mkdtemp(prefix="scrapelab-soak-"))
    extra_env: dict[str, str] = {}
    rig = cluster = None
    if args.rig:
        import yaml

        from workflows.robots.franka.launch import LoopbackRig, spawn_rig, start_loopback_rig, stop_rig

        rig = start_loopback_rig()
        entry = {**rig.entry(), "name": RIG}
        (root / "robots.yml").write_text(yaml.safe_dump({"robots": [entry]}))
        extra_env["SCRAPELAB_ROBOTS"] = str(root / "robots.yml")
        actions.update(RIG_ACTIONS)
        job_kinds += RIG_JOBS
    if args.ray:
        from server.jobs.ray_loopback import LoopbackCluster

        cluster = LoopbackCluster()
        cluster.start({"soak-node": [RIG] if args.rig else []})
        extra_env.update(
            {
                "SCRAPELAB_EXECUTOR": "ray",
                "SCRAPELAB_RAY_ADDRESS": cluster.address,
                "SCRAPELAB_RAY_AUTH_TOKEN": cluster.token,
                "SCRAPELAB_RAY_PLACE_TIMEOUT_S": "60",
            }
        )
        actions.update(RAY_ACTIONS)
    service = Service(root / "data", args.database_url, extra_env)
    service.start()
    client = httpx.Client(base_url=service.url)
    done: Counter[str] = Counter()
    causes: dict[str, set[str]] = {}  # job id -> what the soak did to it
    nodes_added = 0
    deadline = time.monotonic() + args.minutes * 60
    next_sample = 0.0
    try:
        while time.monotonic() < deadline:
            if time.monotonic() >= next_sample:
                service.sample_memory()
                next_sample = time.monotonic() + 15
            action = rng.choices(list(actions), weights=list(actions.values()))[0]
            jobs = all_jobs(client)
            unfinished = [j for j in jobs if j["state"] not in TERMINAL]
            active = [j for j in unfinished if j["state"] in ("running", "needs_attention")]
            if action == "submit" and len(unfinished) < args.max_unfinished:
                _, kind, params = rng.choices(job_kinds, weights=[w for w, _, _ in job_kinds])[0]
                response = request(client, "POST", "/api/jobs", json={"kind": kind, "params": params})
                done["submit" if response is not None and response.status_code == 201 else "submit_refused"] += 1
            elif action == "abort" and unfinished:
                response = request(client, "POST", f"/api/jobs/{rng.choice(unfinished)['id']}/abort")
                done[f"abort_{response.status_code if response is not None else 'error'}"] += 1
            elif action == "reset" and (stuck := [j for j in active if j["state"] == "needs_attention"]):
                response = request(client, "POST", f"/api/jobs/{rng.choice(stuck)['id']}/reset")
                done[f"reset_{response.status_code if response is not None else 'error'}"] += 1
            elif action == "kill_worker" and active:
                victim = rng.choice(active)["id"]
                pid = worker_pid(service.data_dir, victim)
                if pid is not None:
                    os.killpg(pid, signal.SIGKILL)
                    causes.setdefault(victim, set()).add("kill_worker")
                    done["kill_worker"] += 1
            elif action == "kill_rig" and rig is not None:
                for job in unfinished:  # whatever runs or starts on the rig now loses its arm
                    if (job.get("robot") or {}).get("name") == RIG:
                        causes.setdefault(job["id"], set()).add("kill_rig")
                rig.process.kill()
                rig.process.wait(30)
                time.sleep(rng.uniform(0.0, 5.0))
                rig = LoopbackRig(spawn_rig(rig.host, rig.side_port), rig.host, rig.side_port)
                done["kill_rig"] += 1
            elif action == "kill_node" and cluster is not None:
                for job in unfinished:  # any job may have its actor or its seeds there
                    causes.setdefault(job["id"], set()).add("kill_node")
                node = cluster.nodes[-1]
                node.kill()
                cluster.nodes.remove(node)
                nodes_added += 1
                cluster.add_nodes({f"soak-node-{nodes_added}": [RIG] if args.rig else []})
                done["kill_node"] += 1
            elif action in ("restart", "crash"):
                service.sample_memory()
                service.stop(crash=action == "crash")
                time.sleep(rng.uniform(0.0, 3.0))  # workers go on meanwhile
                service.start()
                done[action] += 1
            time.sleep(rng.uniform(0.2, 2.0))
        # Let everything end: free the stuck scrapers, abort what is still waiting after a while.
        drain_deadline = time.monotonic() + 600
        while time.monotonic() < drain_deadline:
            unfinished = [j for j in all_jobs(client) if j["state"] not in TERMINAL]
            if not unfinished:
                break
            for job in unfinished:
                if job["state"] == "needs_attention":
                    request(client, "POST", f"/api/jobs/{job['id']}/reset")
            if time.monotonic() > drain_deadline - 300:
                for job in unfinished:
                    request(client, "POST", f"/api/jobs/{job['id']}/abort")
            time.sleep(2)
        jobs = all_jobs(client)
        problems = []
        states: Counter[str] = Counter()
        for job in jobs:
            states[job["state"]] += 1
            response = request(client, "GET", f"/api/jobs/{job['id']}/events", params={"limit": 10_000})
            events = response.json() if response is not None else []
            ends = [e for e in events if e["kind"] == "state" and e["data"]["to"] in TERMINAL]
            launches = sum(e["kind"] == "worker_started" for e in events)
            if job["state"] not in TERMINAL:
                problems.append(f"job {job['id']} did not end: {job['state']}")
            if len(ends) != 1:
                problems.append(f"job {job['id']} ended {len(ends)} times")
            if launches > 1:
                problems.append(f"job {job['id']} was launched {launches} times")
            reason = job.get("exit_reason") or ""
            given = causes.get(job["id"], set())
            if job["state"] == "failed" and not any(word in reason for c in given for word in CAUSES[c]):
                problems.append(f"job {job['id']} failed with a reason no cause of the soak's explains: {reason!r}")
            if job["state"] == "aborted" and "soak" not in reason:
                problems.append(f"job {job['id']} was aborted, not naming its operator: {reason!r}")
        if cluster is not None:  # a host of an ended job holds a process, and its robot: released
            settle_hosts = time.monotonic() + HOSTS_RELEASED_S
            while (left := hosts_left(cluster)) and time.monotonic() < settle_hosts:
                time.sleep(5)
            problems += [f"job {job_id} ended and its Ray host is still on the cluster" for job_id in left]
        service.sample_memory()
    finally:
        client.close()
        service.stop()
        if rig is not None:
            stop_rig(rig.process)
        if cluster is not None:
            cluster.stop()
    ports = [service.port, service.grpc_port, service.web_port]
    settle = time.monotonic() + 30  # a worker that reported its end may still be closing its viewers
    while leftovers(root, ports) and time.monotonic() < settle:
        time.sleep(1)
    orphans = leftovers(root, ports)
    problems += [f"left over: {line}" for line in orphans]
    log = (root / "service.log").read_text(errors="replace")
    errors = [line for line in log.splitlines() if line.startswith("ERROR") or "Traceback" in line]
    explainable = [pattern for action in done for pattern in EXPLAINED_ERRORS.get(action, ())]
    explained = [line for line in errors if any(pattern in line for pattern in explainable)]
    errors = [line for line in errors if line not in explained]
    problems += [f"log: {line[:200]}" for line in errors[:10]]
    lives = []
    for life in service.lives:
        samples = life["rss"]
        settled = [rss for t, rss in samples if t >= 180] or [rss for _, rss in samples]
        lives.append(
            {
                "minutes": round(samples[-1][0] / 60, 1) if samples else 0,
                "rss_mib_settled": round(settled[0] / 1024, 1) if settled else None,
                "rss_mib_end": round(samples[-1][1] / 1024, 1) if samples else None,
            }
        )
    settled_all = [life["rss_mib_settled"] for life in lives if life["rss_mib_settled"]]
    longest = max(lives, key=lambda life: life["minutes"]) if lives else None
    if longest and longest["rss_mib_settled"] and longest["minutes"] >= 6:
        growth = longest["rss_mib_end"] / longest["rss_mib_settled"]
        if growth > 1.25:
            problems.append(f"memory grew {growth:.2f}x over the longest life ({longest})")
    report = {
        "command": "python benchmarks/soak.py " + " ".join(argv),
        "failed_reasons": dict(Counter(j.get("exit_reason") or "" for j in jobs if j["state"] == "failed")),
        "minutes": args.minutes,
        "seed": args.seed,
        "jobs": len(jobs),
        "states": dict(states),
        "actions": dict(done),
        "service_lives": len(lives),
        "longest_life": longest,
        "rss_mib_first_and_last_life": [settled_all[0], settled_all[-1]] if settled_all else None,
        "lives": lives,
        "log_errors": len(errors),
        "log_errors_explained": dict(Counter(next(p for p in explainable if p in line) for line in explained)),
        "leftover_processes": len(orphans),
        "problems": problems,
        "ok": not problems,
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
