import os
import signal
import subprocess
import sys
import textwrap
from collections import Counter
from pathlib import Path

import pytest
from rerun.chunk import RrdReader

from server.rerun_command import RERUN, analytics_off_env
from workflows.messages import Message, TelemetryMessage
from workflows.scraping.params import ScrapeParams
from workflows.scraping.runner import run_scrape
from workflows.telemetry.scene import ScrapeScene

RERUN_BINARY = RERUN


def tiny_params(**overrides) -> ScrapeParams:
    """Two regions, one pass each, the scripted controller: about 100 control steps."""
    return ScrapeParams(policy="scripted", regions=2, passes=1, **overrides)


def tiny_scene() -> ScrapeScene:
    return ScrapeScene.for_run(tiny_params())


def frames(messages: list[Message]) -> list[TelemetryMessage]:
    return [m for m in messages if isinstance(m, TelemetryMessage)]


def temporal_rows(path: Path) -> Counter:
    """Rows per entity path of a recording, data on a timeline only (static data left out)."""
    rows: Counter = Counter()
    for chunk in RrdReader(path).stream().to_chunks():
        if not chunk.is_static:
            rows[chunk.entity_path] += chunk.num_rows
    return rows


def column(path: Path, entity: str, component: str) -> dict[int, object]:
    """One component of an entity by control step (the ``step`` timeline)."""
    values: dict[int, object] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path == entity and not chunk.is_static:
            batch = chunk.to_record_batch().to_pydict()
            values.update(zip(batch["step"], batch[component], strict=True))
    return values


def static_entities(path: Path) -> set[str]:
    return {chunk.entity_path for chunk in RrdReader(path).stream().to_chunks() if chunk.is_static}


def rerun_env(tmp_path: Path) -> dict[str, str]:
    """The rerun command with a fresh home (no settings of this machine) and its analytics off."""
    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    return {**os.environ, "HOME": str(home), "XDG_DATA_HOME": str(home), **analytics_off_env(home / ".config")}


KILLED_RUN = textwrap.dedent(
    """
    import sys
    import time
    from workflows.messages import TelemetryMessage
    from workflows.protocols import fan_out
    from workflows.scraping.params import ScrapeParams
    from workflows.scraping.runner import run_scrape
    from workflows.telemetry import RerunRecorder, ScrapeScene

    params = ScrapeParams(policy="scripted", regions=24, passes=5)
    scene = ScrapeScene.for_run(params)
    recorder = RerunRecorder(sys.argv[1], scene=scene, flush_every_s=0.2, batch_interval_s=0.05)

    last_step = 0

    def progress(msg):
        global last_step
        if isinstance(msg, TelemetryMessage):
            last_step = msg.step
            if last_step % 50 == 0:
                print(last_step, recorder.frames_flushed, flush=True)

    run_scrape(params, telemetry=fan_out([recorder.sink, progress]))
    while True:  # on a loaded machine the recorder may lag the run: wait here to be killed
        print(last_step, recorder.frames_flushed, flush=True)
        time.sleep(0.1)
    """
)


def record_and_kill(path: Path, flushed_at_least: int = 300) -> tuple[int, int]:
    """Record a full scraping run to ``path`` in a process of its own and SIGKILL it mid-run, once
    at least ``flushed_at_least`` frames are known to be in the file. Returns the run's last step
    and the frames flushed by then: the file holds at least those, at most up to that step."""
    job = subprocess.Popen([sys.executable, "-c", KILLED_RUN, str(path)], stdout=subprocess.PIPE, text=True)
    assert job.stdout is not None
    step = flushed = 0
    for line in job.stdout:
        step, flushed = map(int, line.split())
        if flushed >= flushed_at_least:
            break
    job.send_signal(signal.SIGKILL)
    job.wait(timeout=30)
    job.stdout.close()
    assert job.returncode == -signal.SIGKILL and flushed >= flushed_at_least
    return step, flushed


@pytest.fixture(scope="session")
def run_messages() -> list[Message]:
    """The messages of one tiny run, as telemetry gets them (telemetry frames with their goal)."""
    messages: list[Message] = []
    run_scrape(tiny_params(), telemetry=messages.append)
    return messages
