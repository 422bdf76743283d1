"""Recorded protocol messages: a JSON-lines file (a job's ``messages.jsonl``) read back for replay."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)


def load_messages(path: str | Path) -> list[dict[str, Any]]:
    """The messages of a JSON-lines file, in order. A last line cut short (the writer was killed) is
    skipped; any other line that is not a JSON object raises ValueError naming the line."""
    lines = Path(path).read_text().splitlines()
    messages = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            msg = json.loads(line)
        except json.JSONDecodeError as err:
            if number == len(lines):
                logger.warning("%s: last line is incomplete (the run was cut off); skipped", path)
                break
            raise ValueError(f"{path}:{number}: not JSON ({err})") from err
        if not isinstance(msg, dict):
            raise ValueError(f"{path}:{number}: expected a JSON object, got {type(msg).__name__}")
        messages.append(msg)
    return messages
