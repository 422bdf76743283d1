import os
from collections import Counter
from pathlib import Path

import pytest
import rerun_cli
from rerun.chunk import RrdReader

from workflows.scraping.params import ScrapeParams
from workflows.scraping.runner import run_scrape

RERUN_BINARY = Path(rerun_cli.__file__).parent / "rerun"


def tiny_params(**overrides) -> ScrapeParams:
    """Two regions, one pass each, the scripted controller: about 100 control steps."""
    return ScrapeParams(policy="scripted", regions=2, passes=1, **overrides)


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
    """The rerun command with a fresh home: its first-start notice, no settings of this machine."""
    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    return {**os.environ, "HOME": str(home), "XDG_CONFIG_HOME": str(home / ".config"), "XDG_DATA_HOME": str(home)}


@pytest.fixture(scope="session")
def run_messages() -> list[dict]:
    """The protocol messages of one tiny run (telemetry frames with their goal)."""
    messages: list[dict] = []
    run_scrape(tiny_params(), telemetry=messages.append)
    return messages
