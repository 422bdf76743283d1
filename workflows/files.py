"""Run files: atomic writes and JSON lines, with one rule for a line cut short.

Every file a run writes or reads back (a job's ``messages.jsonl`` and ``commands.jsonl``, training's
``metrics.jsonl``, ``progress.json``, ``exit.json``, a model) goes through here.

**Atomic writes**: a temporary file in the same directory, flushed to disk, then renamed over the
target, so a process killed at any moment leaves either the previous complete file or the new one.

**JSON lines** are appended one whole line per write and flushed. The one rule for reading them:
a line is *complete* when it ends with a newline. The last line of a file without one is still
being written, or its writer was killed mid-line: it is never returned, and a reader tailing the
file from an offset reads it again, whole, once its newline has come. A complete line that is not a
JSON object (a torn write followed by more lines, a stray edit) is skipped with a warning naming the
file and line; nothing after it is lost.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

JsonObject = dict[str, Any]


# -- atomic writes ------------------------------------------------------------------------------
def write_atomically(path: Path, write: Callable[[str], object], suffix: str = ".tmp") -> None:
    """``write(tmp)`` a temporary file next to ``path``, flush it to disk, then rename it over ``path``.

    The temporary file is a dotfile (``.<stem>.<random><suffix>``): listings of a run's files leave
    it out. On any error it is removed and the error raised (a full disk: ``OSError`` ENOSPC).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=suffix)
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; run files are for others to read too
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    write_atomically(path, lambda tmp: Path(tmp).write_text(text))


def atomic_write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, default=str))


def read_json(path: Path) -> Any | None:
    """A whole JSON file written atomically; None when it is absent or not JSON (yet)."""
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, NotADirectoryError, json.JSONDecodeError, UnicodeDecodeError):
        return None


# -- JSON lines ---------------------------------------------------------------------------------
def json_line(record: JsonObject) -> bytes:
    """One record as the line that is written for it (``default=str``: dates, paths)."""
    return (json.dumps(record, default=str) + "\n").encode()


def append_jsonl(path: Path, record: JsonObject) -> None:
    """Append one record as one ``write`` of a whole line with ``O_APPEND``: concurrent appenders'
    lines never interleave, and readers see whole lines as they come."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        _write_all(fd, json_line(record))
    finally:
        os.close(fd)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def read_jsonl_from(path: Path, offset: int = 0) -> tuple[list[JsonObject], int]:
    """The complete lines of ``path`` from byte ``offset``, and the offset to read from next time.

    A last line with no newline yet is left for the next read (the offset stops before it). An
    absent file is empty.
    """
    try:
        with open(path, "rb") as handle:
            handle.seek(offset)
            chunk = handle.read()
    except (FileNotFoundError, NotADirectoryError):
        return [], offset
    end = chunk.rfind(b"\n")
    if end < 0:
        return [], offset
    return _parse_lines(path, chunk[: end + 1], offset), offset + end + 1


def read_jsonl(path: Path) -> list[JsonObject]:
    """Every complete line of ``path`` (see the module's rule for a line cut short)."""
    return read_jsonl_from(path, 0)[0]


def _parse_lines(path: Path, chunk: bytes, offset: int) -> list[JsonObject]:
    records = []
    position = offset
    for line in chunk.splitlines(keepends=True):
        start, position = position, position + len(line)
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            logger.warning("%s: the line at byte %d is not JSON (%s): skipped", path, start, err)
            continue
        if not isinstance(record, dict):
            logger.warning("%s: the line at byte %d is not a JSON object: skipped", path, start)
            continue
        records.append(record)
    return records


class JsonLinesTail:
    """Follows a JSON-lines file another process appends to: each ``read()`` returns the complete
    lines written since the last one. ``offset`` may be kept and given back to resume elsewhere."""

    def __init__(self, path: Path, offset: int = 0) -> None:
        self.path = path
        self.offset = offset

    def read(self) -> list[JsonObject]:
        records, self.offset = read_jsonl_from(self.path, self.offset)
        return records


class JsonLinesWriter:
    """A JSON-lines file kept open by its one writer (a worker's ``messages.jsonl``): thread-safe,
    each line written whole and flushed as it comes."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self._lock = threading.Lock()

    def write(self, record: JsonObject) -> None:
        line = json_line(record)
        with self._lock:
            if self._fd < 0:
                raise ValueError(f"{self.path} is closed")
            _write_all(self._fd, line)

    def close(self) -> None:
        with self._lock:
            if self._fd >= 0:
                os.close(self._fd)
                self._fd = -1
