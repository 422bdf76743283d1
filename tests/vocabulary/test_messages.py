"""The run-message vocabulary: what crosses between a run, its worker, the service and the dashboard."""

from __future__ import annotations

import json

import pytest

from workflows.messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    SEVERITY,
    Command,
    CommandName,
    EventKind,
    EventMessage,
    NewerSchemaVersion,
    ResultMessage,
    Severity,
    StateMessage,
    TelemetryMessage,
    message_schemas,
    parse_command,
    parse_message,
    to_wire,
)


def telemetry() -> TelemetryMessage:
    return TelemetryMessage(
        step=3,
        sim_time=0.125,
        joints=[0.1] * 7,
        tcp=[0.5, 0.0, 0.2],
        tcp_orientation=[0.0, 0.0, 0.0, 1.0],
        force=[0.0, 0.0, -4.5],
        contact=True,
        goal=[0.5, 0.0, 0.1],
        region=2,
        pass_index=1,
    )


def test_every_message_survives_the_wire_as_json() -> None:
    sent = [
        StateMessage(state="scraping", reason="", region=0, pass_index=0),
        EventMessage(kind=EventKind.force_limit, message="|Fz| 21 N", region=1, pass_index=2, data={"force_n": 21.0}),
        telemetry(),
        ResultMessage(state="succeeded", reason="all selected regions scraped", summary={"powder_recovered": 0.9}),
    ]
    for msg in sent:
        line = json.dumps(to_wire(msg))
        assert parse_message(json.loads(line)) == msg
    wire = to_wire(telemetry())
    assert wire["v"] == SCHEMA_VERSION and wire["type"] == "telemetry" and wire["pass"] == 1  # "pass", as before
    assert "reward" not in wire  # unset optional fields are left out


def test_a_message_from_a_newer_schema_version_is_refused_with_what_to_do() -> None:
    newer = {**to_wire(telemetry()), "v": SCHEMA_VERSION + 1, "torque": [0.0] * 7}
    with pytest.raises(NewerSchemaVersion, match=r"newer than this scrapelab's .*upgrade scrapelab"):
        parse_message(newer)
    with pytest.raises(NewerSchemaVersion):
        parse_command({"v": SCHEMA_VERSION + 1, "cmd": "abort"})


@pytest.mark.parametrize(
    ("data", "says"),
    [
        ({"v": 2, "type": "telemetri", "step": 1}, "unknown message type 'telemetri'"),
        ({"v": 2, "type": "state"}, "not a valid state message: state: Field required"),
        ({"v": 2, "type": "event", "kind": "exploded", "message": "?"}, "kind"),
        ({"v": "2", "type": "state", "state": "x"}, "no valid schema version"),
        ([1, 2], "a message is a JSON object"),
    ],
)
def test_a_malformed_message_says_what_is_wrong(data: object, says: str) -> None:
    with pytest.raises(ValueError, match=says):
        parse_message(data)


def test_version_1_recordings_still_read_as_they_were_meant() -> None:
    """Jobs recorded before the vocabulary: an event's own fields flat, a run's result summary-only."""
    event = parse_message(
        {
            "v": 1,
            "type": "event",
            "t": 1.0,
            "kind": "vial_rotated",
            "message": "m",
            "region": 3,
            "pass": 0,
            "angle_rad": 0.26,
        }
    )
    assert isinstance(event, EventMessage) and event.data == {"angle_rad": 0.26} and event.region == 3
    result = parse_message({"v": 1, "type": "result", "summary": {"state": "aborted", "reason": "aborted by alice"}})
    assert isinstance(result, ResultMessage) and (result.state, result.reason) == ("aborted", "aborted by alice")


def test_commands_are_named_and_checked() -> None:
    assert parse_command({"cmd": "reset", "by": "alice"}) == Command(cmd=CommandName.reset, by="alice")
    with pytest.raises(ValueError, match=r"expected \{'cmd': one of \['abort', 'heartbeat', 'reset'\]\}"):
        parse_command({"cmd": "explode"})


def test_every_event_kind_has_a_severity_and_the_published_schema_names_them_all() -> None:
    assert SEVERITY[EventKind.force_limit] is Severity.warning and SEVERITY[EventKind.tool_taken] is Severity.info
    assert EventMessage(kind=EventKind.stuck, message="").severity is Severity.error
    schemas = message_schemas()
    assert schemas["version"] == SCHEMA_VERSION
    assert set(schemas["message_types"]) == set(MESSAGE_TYPES)
    assert schemas["event_kinds"]["force_limit"] == "warning"
    json.dumps(schemas)  # publishable as it is
    kinds = schemas["messages"]["$defs"]["EventKind"]["enum"]
    assert set(kinds) == {kind.value for kind in EventKind}
