"""An experiment's seeds as Ray actors spread over a cluster's nodes, each seed's files brought back.

Used by an experiment's worker when it runs on a Ray cluster (the service's Ray executor tells it
the cluster in ``SCRAPELAB_RAY_ADDRESS``): each seed is an actor that asks for one CPU (and a GPU,
where ``SCRAPELAB_RAY_SEED_GPUS`` asks for one), placed with ``SPREAD``, which runs the same
``scrapelab train`` process as a local seed in a directory of its node. The experiment reads the
seed's progress and evaluations from the seed's directory beside it, as for a local seed: this
module copies ``progress.json`` and ``metrics.jsonl`` back every second, and every file of the seed
when it has ended. A ``STOP`` file in the seed's directory (an abort) is passed on to its node.

The actors belong to the experiment's worker: when it dies, Ray removes them, and each seed's
process gets SIGTERM (the parent-death signal) and stops with a checkpoint.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from workflows.files import write_atomically
from workflows.processes import die_with_parent
from workflows.training.config import TrainConfig

logger = logging.getLogger(__name__)

ADDRESS = "SCRAPELAB_RAY_ADDRESS"
NAMESPACE = "SCRAPELAB_RAY_NAMESPACE"
SEED_GPUS = "SCRAPELAB_RAY_SEED_GPUS"
LIVE_FILES = ("progress.json", "metrics.jsonl")
SYNC_PERIOD_S = 1.0
CHUNK = 8 << 20


class SeedHost:
    """One seed's ``scrapelab train`` process on a node, and its directory (the actor's class)."""

    def __init__(self, name: str) -> None:
        import ray

        self.node = f"{ray.get_runtime_context().get_node_id()[:12]}@{ray.util.get_node_ip_address()}"
        base = os.environ.get("SCRAPELAB_RAY_JOBS_DIR") or str(Path(tempfile.gettempdir()) / "scrapelab-ray-jobs")
        self.run_dir = Path(base) / "seeds" / name
        self.process: subprocess.Popen[bytes] | None = None

    def start(self, config_text: str, env: dict[str, str]) -> str:
        if self.process is None:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            config = self.run_dir / "requested_config.yaml"
            config.write_text(config_text)
            with open(self.run_dir / "train.log", "wb") as log:
                self.process = subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "scrapelab.cli",
                        "train",
                        "--config",
                        str(config),
                        "--out",
                        str(self.run_dir),
                    ],
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env={**os.environ, **env},
                    start_new_session=True,
                    preexec_fn=die_with_parent,  # only prctl: safe between fork and exec
                )
        return self.node

    def poll(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def stop(self) -> None:
        (self.run_dir / "STOP").touch()

    def files(self, names: list[str] | None = None) -> list[tuple[str, int]]:
        """(relative path, size) of the seed's files: those ``names``, or all."""
        paths = [self.run_dir / n for n in names] if names is not None else sorted(self.run_dir.rglob("*"))
        return [(p.relative_to(self.run_dir).as_posix(), p.stat().st_size) for p in paths if p.is_file()]

    def read_chunk(self, relative: str, offset: int, size: int) -> bytes:
        path = (self.run_dir / relative).resolve()
        if not path.is_relative_to(self.run_dir.resolve()):
            raise ValueError(f"{relative!r} is outside the seed's directory")
        with open(path, "rb") as handle:
            handle.seek(offset)
            return handle.read(size)

    def remove(self) -> None:
        if self.process is not None and self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signal.SIGKILL)
        shutil.rmtree(self.run_dir, ignore_errors=True)


# A seed's node that does not answer this long is taken as lost (Ray marks a dead node within its
# health checks, ~30 s by default), if Ray has not said so first.
UNANSWERED_LOST_S = 120.0


class RaySeed:
    """A seed on the cluster, as the experiment sees a seed's process: ``poll()`` for its exit code."""

    def __init__(self, actor: Any, run_dir: Path, config_text: str, env: dict[str, str]) -> None:
        self.actor = actor
        self.run_dir = run_dir
        self._start_args = (config_text, env)
        self.node: str | None = None
        self.failure: str | None = None  # why it ended without an exit code of its own (its node was lost)
        self._code: int | None = None
        self._synced = float("-inf")
        self._stop_sent = False
        self._unanswered_since: float | None = None  # its actor unavailable since (monotonic)

    def poll(self) -> int | None:
        import ray
        from ray.exceptions import ActorUnavailableError, RayActorError

        if self._code is not None:
            return self._code
        try:
            if self.node is None:
                self.node = ray.get(self.actor.start.remote(*self._start_args))
            if not self._stop_sent and (self.run_dir / "STOP").exists():
                ray.get(self.actor.stop.remote())
                self._stop_sent = True
            code = ray.get(self.actor.poll.remote())
            self._unanswered_since = None
            if code is None:
                if time.monotonic() - self._synced >= SYNC_PERIOD_S:
                    self._copy(list(LIVE_FILES))
                    self._synced = time.monotonic()
                return None
            self._copy(None)
            ray.get(self.actor.remove.remote())
            ray.kill(self.actor)
            self._code = int(code)
        except ActorUnavailableError as err:
            # Its node does not answer: killed, or only slow. Ray finds a dead node out within its
            # health checks, and the next call then says "node has died"; until then it is asked again.
            now = time.monotonic()
            if self._unanswered_since is None:
                self._unanswered_since = now
            if now - self._unanswered_since < UNANSWERED_LOST_S:
                return None
            self.failure = f"node lost: its Ray node has not answered for {UNANSWERED_LOST_S:.0f} s ({str(err)[:160]})"
            self._code = -1
        except RayActorError as err:
            text = str(err)
            lost = "node has died" in text or "NODE_DIED" in text
            self.failure = "node lost: the Ray node that ran it died" if lost else f"its Ray actor died: {text[:200]}"
            self._code = -1
        return self._code

    def _copy(self, names: list[str] | None) -> None:
        import ray

        listed = [(rel, size) for rel, size in ray.get(self.actor.files.remote(names)) if rel != "STOP"]
        # Every chunk of every file asked for at once: one round trip's wait, not one per chunk.
        chunks = {
            rel: [self.actor.read_chunk.remote(rel, offset, CHUNK) for offset in range(0, max(size, 1), CHUNK)]
            for rel, size in listed
        }
        for relative, refs in chunks.items():
            parts: list[bytes] = ray.get(refs)

            def write(tmp: str, parts: list[bytes] = parts) -> None:
                with open(tmp, "wb") as handle:
                    for part in parts:
                        handle.write(part)

            write_atomically(self.run_dir / relative, write)


class RaySeeds:
    """Starts an experiment's seeds on the cluster named by the environment (see the module's doc)."""

    def __init__(self, address: str, namespace: str) -> None:
        import ray

        # Before the experiment installs its own SIGTERM handler: ray.init installs one too.
        ray.init(address=address, namespace=namespace, log_to_driver=False, logging_level=logging.WARNING)
        gpus = float(os.environ.get(SEED_GPUS, "0") or 0)
        self.host = ray.remote(num_cpus=1, num_gpus=gpus, max_restarts=0, max_task_retries=0)(SeedHost)
        self.capacity = max(1, int(ray.cluster_resources().get("CPU", 1)))  # seeds at once, by default

    def __call__(self, config: TrainConfig, seed: int, run_dir: Path, quiet: bool) -> RaySeed:
        run_dir.mkdir(parents=True, exist_ok=True)
        text = yaml.safe_dump(json.loads(config.model_copy(update={"seed": seed}).model_dump_json()))
        (run_dir / "requested_config.yaml").write_text(text)
        actor = self.host.options(scheduling_strategy="SPREAD").remote(f"{run_dir.parent.name}-{run_dir.name}")
        env = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "SCRAPELAB_TORCH_THREADS": "1"}
        started = RaySeed(actor, run_dir, text, env)
        started.poll()  # placed and started (waits for a free CPU on the cluster)
        return started


def seeds_on_ray() -> RaySeeds | None:
    """The cluster's seed starter when this worker runs on a Ray cluster; None otherwise."""
    address = os.environ.get(ADDRESS)
    if not address:
        return None
    return RaySeeds(address, os.environ.get(NAMESPACE, "scrapelab"))
