"""A job's recorded messages read back for replay: typed, with one rule for a torn line, old jobs too."""

import json
import logging
import math

import pytest

from tests.telemetry.conftest import tiny_scene
from workflows.messages import (
    EventKind,
    EventMessage,
    NewerSchemaVersion,
    ResultMessage,
    StateMessage,
    TelemetryMessage,
    to_wire,
)
from workflows.telemetry import load_messages
from workflows.telemetry.trajectory import Trajectory


def frame(step: int, **fields) -> dict:
    return {
        "v": 1,
        "type": "telemetry",
        "t": 1700000000.0 + step,
        "step": step,
        "sim_time": step * 0.04,
        "joints": [0.0, 0.1, 0.0, -2.0, 0.0, 2.0, 0.8],
        "tcp": [0.0, 0.01, 0.05],
        "tcp_orientation": [1.0, 0.0, 0.0, 0.0],
        "force": [0.0, 0.5, 1.0],
        "contact": True,
        "goal": [0.0, 0.012, 0.005],
        "region": 0,
        "pass": 0,
        **fields,
    }


def write_lines(path, lines: list[str]) -> None:
    path.write_text("".join(line + "\n" for line in lines))


def test_a_recorded_run_reads_back_as_the_typed_messages_it_was(tmp_path):
    sent = [
        StateMessage(state="scraping", region=0, pass_index=0),  # type: ignore[call-arg]
        TelemetryMessage.model_validate(frame(1, v=2)),
        EventMessage(kind=EventKind.force_limit, message="|Fz| 21 N", data={"force_n": 21.0}),
        ResultMessage(state="succeeded", reason="done", summary={"passes_done": 1}),
    ]
    path = tmp_path / "messages.jsonl"
    write_lines(path, [json.dumps(to_wire(m)) for m in sent])
    assert load_messages(path) == sent


def test_a_torn_last_line_and_lines_that_are_no_message_are_skipped_with_a_warning(tmp_path, caplog):
    path = tmp_path / "messages.jsonl"
    lines = [
        json.dumps(frame(1)),
        json.dumps({"v": 2, "type": "gossip", "t": 1.0}),  # a type this scrapelab does not know
        json.dumps({k: v for k, v in frame(2).items() if k != "joints"}),  # a frame without its joints
        json.dumps(frame(3)),
    ]
    path.write_text("".join(line + "\n" for line in lines) + '{"v": 2, "type": "telem')  # killed mid-line
    with caplog.at_level(logging.WARNING):
        messages = load_messages(path)
    assert [m.step for m in messages if isinstance(m, TelemetryMessage)] == [1, 3]
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 2
    assert "message 2" in warnings[0] and "gossip" in warnings[0] and str(path) in warnings[0]
    assert "message 3" in warnings[1] and "joints" in warnings[1]


def test_a_message_of_a_newer_schema_version_is_refused_with_what_to_do(tmp_path):
    path = tmp_path / "messages.jsonl"
    write_lines(path, [json.dumps(frame(1)), json.dumps({**frame(2), "v": 99})])
    with pytest.raises(NewerSchemaVersion, match=r"message 2.*upgrade scrapelab"):
        load_messages(path)


def test_a_job_recorded_before_the_typed_vocabulary_still_replays(tmp_path):
    """Version 1: untyped dicts, an event's own fields beside the common ones, a result with its
    state inside the summary (lines as an older scrapelab wrote them)."""
    v1 = [
        {"v": 1, "type": "state", "t": 1.0, "state": "scraping", "reason": "", "region": 0, "pass": 0},
        frame(1),
        frame(2),
        {
            "v": 1,
            "type": "event",
            "t": 2.0,
            "kind": "vial_rotated",
            "message": "vial turned to region 2",
            "region": 1,
            "pass": 0,
            "sim_time": 0.08,
            "angle_rad": math.pi / 2,
        },
        frame(3, region=1),
        {"v": 1, "type": "result", "t": 3.0, "summary": {"state": "succeeded", "reason": "all scraped"}},
    ]
    path = tmp_path / "messages.jsonl"
    write_lines(path, [json.dumps(m) for m in v1])
    messages = load_messages(path)
    event = messages[3]
    assert isinstance(event, EventMessage) and event.kind is EventKind.vial_rotated
    assert event.data == {"angle_rad": pytest.approx(math.pi / 2)}
    result = messages[-1]
    assert isinstance(result, ResultMessage) and (result.state, result.reason) == ("succeeded", "all scraped")
    replay = Trajectory(tiny_scene(), messages)
    assert len(replay) == 3
    assert [replay.frame(i).vial_rotation for i in range(3)] == pytest.approx([0.0, 0.0, math.pi / 2])
    assert replay.frame(2).status == "scraping · region 2 · pass 1"
