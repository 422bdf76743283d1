"""The supervisor's link to a local worker: the files of its job directory (server/jobs/transport.py)."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from server.jobs import channel
from server.jobs.executor import LocalProcessExecutor
from server.jobs.transport import JobDirectory, Transport
from workflows.messages import Command, CommandName, EventKind, EventMessage, StateMessage, parse_message
from workflows.protocols import CommandQueue


def test_the_worker_s_messages_are_read_once_each_from_where_the_last_read_stopped(tmp_path: Path) -> None:
    link: Transport = LocalProcessExecutor().transport(tmp_path)
    assert link.read_messages(0) == ([], 0)  # before the worker wrote anything
    writer = channel.MessageWriter(tmp_path)
    writer(StateMessage(state="scraping", region=0, pass_index=0))
    first, offset = link.read_messages(0)
    writer(EventMessage(kind=EventKind.force_limit, message="|Fz| 21 N", data={"force_n": 21.0}))
    with open(tmp_path / channel.MESSAGES, "ab") as handle:
        handle.write(b'{"v": 2, "type": "state", "sta')  # the worker is midway through a line
    second, offset = link.read_messages(offset)
    assert [parse_message(m) for m in first] == [
        StateMessage(state="scraping", region=0, pass_index=0, t=first[0]["t"])
    ]
    assert [m["kind"] for m in second] == ["force_limit"] and second[0]["data"] == {"force_n": 21.0}
    assert link.read_messages(offset) == ([], offset)  # the half line waits for its end
    writer.close()


def test_a_command_appended_while_the_worker_is_reading_arrives_once_in_order(tmp_path: Path) -> None:
    link = JobDirectory(tmp_path)
    commands = CommandQueue()
    reader = channel.CommandFileReader(tmp_path, commands, period_s=0.0005)
    reader.start()  # reads the file in a loop, as the worker does, while the commands are appended
    sent = [Command(cmd=CommandName.heartbeat, by=f"beat {n}") for n in range(300)]
    senders = [threading.Thread(target=lambda part=sent[i::3]: [link.send_command(c) for c in part]) for i in range(3)]
    for sender in senders:
        sender.start()
    for sender in senders:
        sender.join()
    received: list[Command] = []
    deadline = time.monotonic() + 10
    while len(received) < len(sent) and time.monotonic() < deadline:
        received += commands.poll()
        time.sleep(0.01)
    assert sorted(c.by or "" for c in received) == sorted(c.by or "" for c in sent)  # each once, none torn
    for part in range(3):  # each sender's commands in the order it sent them
        mine = [c.by for c in received if c.by in {s.by for s in sent[part::3]}]
        assert mine == [s.by for s in sent[part::3]]


def test_a_line_in_commands_that_is_not_a_command_is_skipped(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    (tmp_path / channel.COMMANDS).write_text('{"cmd": "explode"}\n{"v": 2, "cmd": "abort", "by": "olive"}\n')
    commands = CommandQueue()
    assert channel.CommandFileReader(tmp_path, commands).read() == 1
    assert commands.poll() == [Command(cmd=CommandName.abort, by="olive")]
    assert "explode" in caplog.text


def test_heartbeat_identity_exit_record_and_output_through_the_link(tmp_path: Path) -> None:
    link = JobDirectory(tmp_path)
    assert link.heartbeat_age() is None and link.read_exit() is None and link.read_worker_id() is None
    (tmp_path / channel.HEARTBEAT).touch()
    os.utime(tmp_path / channel.HEARTBEAT, (time.time() - 30, time.time() - 30))
    age = link.heartbeat_age()
    assert age is not None and 29 < age < 60
    channel.write_worker_id(tmp_path, "1234:5678")
    channel.write_exit(tmp_path, {"state": "succeeded", "reason": "done", "result": None})
    (tmp_path / channel.LOG).write_text("starting\nTraceback (most recent call last):\nValueError: bad vial\n\n")
    assert link.read_worker_id() == "1234:5678"
    assert link.read_exit() == {"state": "succeeded", "reason": "done", "result": None}
    assert link.log_tail() == "ValueError: bad vial"


def test_a_command_that_cannot_be_delivered_raises(tmp_path: Path) -> None:
    with pytest.raises(OSError):
        JobDirectory(tmp_path / "gone").send_command(Command(cmd=CommandName.abort, by="olive"))


def test_a_libraries_start_up_line_is_never_a_workers_last_output(tmp_path: Path) -> None:
    link = JobDirectory(tmp_path)
    (tmp_path / channel.LOG).write_text("pybullet build time: Jan 29 2025 23:17:20\n" * 2)
    assert link.log_tail() == ""  # nothing the worker said itself
    (tmp_path / channel.LOG).write_text(
        "pybullet build time: Jan 29 2025 23:17:20\nValueError: bad vial\n(viser) Server stopped\n"
    )
    assert link.log_tail() == "ValueError: bad vial"


def test_a_worker_that_died_of_a_full_disk_fails_saying_so(tmp_path: Path) -> None:
    from server.jobs.supervisor import died_reason

    # As a worker killed by a full disk leaves its log: the error, then a line cut off half-way.
    (tmp_path / channel.LOG).write_text(
        'Traceback (most recent call last):\n  File "x.py", line 1, in <module>\n'
        "OSError: [Errno 28] No space left on device\n    re"
    )
    reason = died_reason("exit code 1", JobDirectory(tmp_path).log_tail(5), tmp_path)
    assert reason.startswith("the worker died (exit code 1) without finishing: the disk of its job directory is full")
    assert reason.endswith("last output: OSError: [Errno 28] No space left on device"), reason
    (tmp_path / channel.LOG).write_text("pybullet build time: Jan 29 2025 23:17:20\n")
    assert died_reason("killed by SIGKILL", JobDirectory(tmp_path).log_tail(5), tmp_path) == (
        "the worker died (killed by SIGKILL) without finishing"
    )
