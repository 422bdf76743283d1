"""The one file layer: JSON lines with one rule for a line cut short, and atomic writes."""

from __future__ import annotations

import json
import logging
import os
import threading
from pathlib import Path

import pytest

from workflows.files import (
    JsonLinesTail,
    JsonLinesWriter,
    append_jsonl,
    atomic_write_json,
    read_json,
    read_jsonl,
    read_jsonl_from,
)


def test_a_torn_last_line_is_not_read_until_its_newline_comes(tmp_path: Path) -> None:
    path = tmp_path / "messages.jsonl"
    append_jsonl(path, {"n": 1})
    with open(path, "ab") as handle:
        handle.write(b'{"n": 2, "long')  # the writer is midway through a line (or was killed there)
    assert read_jsonl(path) == [{"n": 1}]
    tail = JsonLinesTail(path)
    assert tail.read() == [{"n": 1}]
    assert tail.read() == []  # the half line is not consumed...
    with open(path, "ab") as handle:
        handle.write(b'": true}\n')
    assert tail.read() == [{"n": 2, "long": True}]  # ...and is read whole once it is complete
    assert read_jsonl(path) == [{"n": 1}, {"n": 2, "long": True}]


def test_a_broken_line_inside_the_file_is_skipped_and_nothing_after_it_is_lost(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "metrics.jsonl"
    path.write_bytes(b'{"n": 1}\n{"n": 2, "cut\n[1, 2]\n\n{"n": 3}\n')
    with caplog.at_level(logging.WARNING):
        assert read_jsonl(path) == [{"n": 1}, {"n": 3}]
    assert "metrics.jsonl: the line at byte 9 is not JSON" in caplog.text
    assert "not a JSON object" in caplog.text


def test_reading_from_an_offset_resumes_where_the_last_read_stopped(tmp_path: Path) -> None:
    path = tmp_path / "messages.jsonl"
    assert read_jsonl_from(path, 0) == ([], 0)  # not written yet
    for n in range(3):
        append_jsonl(path, {"n": n})
    first, offset = read_jsonl_from(path, 0)
    append_jsonl(path, {"n": 3})
    rest, end = read_jsonl_from(path, offset)
    assert [r["n"] for r in first] == [0, 1, 2] and rest == [{"n": 3}] and end == path.stat().st_size


def test_appends_from_many_threads_never_interleave(tmp_path: Path) -> None:
    path = tmp_path / "commands.jsonl"
    writer = JsonLinesWriter(tmp_path / "messages.jsonl")
    big = "x" * 20_000  # longer than a pipe's atomic write: a file append is still one line

    def append(who: int) -> None:
        for n in range(50):
            append_jsonl(path, {"who": who, "n": n, "pad": big})
            writer.write({"who": who, "n": n})

    threads = [threading.Thread(target=append, args=(who,)) for who in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    writer.close()
    assert len(read_jsonl(path)) == 200 and len(read_jsonl(tmp_path / "messages.jsonl")) == 200
    with pytest.raises(ValueError, match="is closed"):
        writer.write({"late": True})


def test_an_atomic_write_leaves_the_old_file_or_the_new_one_never_half(tmp_path: Path) -> None:
    path = tmp_path / "exit.json"
    atomic_write_json(path, {"state": "running"})

    class Unserialisable:
        def __str__(self) -> str:
            raise RuntimeError("cannot render")

    with pytest.raises(RuntimeError):
        atomic_write_json(path, {"state": Unserialisable()})
    assert read_json(path) == {"state": "running"}
    assert [p.name for p in tmp_path.iterdir()] == ["exit.json"]  # no temporary file left behind
    assert oct(os.stat(path).st_mode & 0o777) == "0o644"
    assert read_json(tmp_path / "absent.json") is None
    (tmp_path / "torn.json").write_text('{"state": ')
    assert read_json(tmp_path / "torn.json") is None
    assert json.loads(path.read_text()) == {"state": "running"}
