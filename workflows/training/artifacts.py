"""Run artifacts written atomically: a temporary file in the same directory, then a rename.

A run killed at any moment therefore leaves either the previous complete file or the new one.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # only a type: importing this module must not load torch (the web process uses it)
    from stable_baselines3.common.base_class import BaseAlgorithm


def write_atomically(path: Path, write: Callable[[str], object], suffix: str = ".tmp") -> None:
    """``write(tmp)`` a temporary file next to ``path``, flush it to disk, then rename it over ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=suffix)
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; artifacts are for others to read too
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    write_atomically(path, lambda tmp: Path(tmp).write_text(text))


def save_model_atomically(model: BaseAlgorithm, path: Path) -> None:
    """``model.save`` to a temporary zip next to ``path``, then rename it over ``path``."""
    write_atomically(path, model.save, suffix=".zip")


def append_jsonl(path: Path, record: dict[str, Any]) -> None:
    """One JSON line, flushed: readers see whole lines as they come."""
    with open(path, "a") as handle:
        handle.write(json.dumps(record) + "\n")
        handle.flush()


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The complete lines of a JSON-lines file (a torn last line from a killed writer is skipped)."""
    if not path.exists():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records
