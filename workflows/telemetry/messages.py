"""Recorded run messages: a job's ``messages.jsonl`` read back, typed, for replay."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from workflows.files import read_jsonl
from workflows.messages import Message, NewerSchemaVersion, parse_message

logger = logging.getLogger(__name__)


def load_messages(path: str | Path) -> list[Message]:
    """The messages of a JSON-lines file, in order, as typed messages.

    The file is read by :mod:`workflows.files` (its one rule: a last line cut short is left out, a
    line that is not a JSON object is skipped with a warning). A line that is not a message this
    scrapelab knows (an unknown type, a missing field) is skipped with a warning naming it (its
    number among the file's JSON objects, and its start);
    version-1 lines (jobs recorded before the typed vocabulary) are read as they were meant.

    Raises :class:`~workflows.messages.NewerSchemaVersion` for a message of a newer schema version
    than this scrapelab reads: upgrade it to replay that job.
    """
    path = Path(path)
    messages = []
    for number, record in enumerate(read_jsonl(path), start=1):
        try:
            messages.append(parse_message(record))
        except NewerSchemaVersion as err:
            raise NewerSchemaVersion(f"{path}, message {number}: {err}") from err
        except ValueError as err:
            logger.warning("%s, message %d (%.60s): %s; skipped", path, number, json.dumps(record), err)
    return messages
