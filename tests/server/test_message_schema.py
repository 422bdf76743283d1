"""The published run-message vocabulary (``GET /api/schemas/messages``) and the dashboard that reads it.

The dashboard's convention (web/js/messages.js): it declares the run's message types it handles
(``HANDLED_TYPES``) and those it ignores (``IGNORED_TYPES``); a page names a message type only as a
key of the handlers it gives ``onMessages``, and an event's importance only by its severity. These
tests read the JavaScript sources and hold them to the schema in both directions.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from tests.server.conftest import make_settings
from workflows.messages import message_schemas

WEB_JS = Path(__file__).resolve().parents[2] / "web" / "js"
SCHEMA = message_schemas()


def js_sources() -> dict[str, str]:
    return {path.relative_to(WEB_JS).as_posix(): path.read_text() for path in sorted(WEB_JS.rglob("*.js"))}


def _array(source: str, name: str) -> list[str]:
    found = re.search(rf"export const {name} = Object\.freeze\(\[(.*?)\]\)", source, re.S)
    assert found, f"web/js/messages.js declares no {name} (Object.freeze([...]))"
    return re.findall(r'"(\w+)"', found.group(1))


def _object_keys(source: str, name: str) -> list[str]:
    found = re.search(rf"export const {name} = Object\.freeze\(\{{(.*?)\}}\)", source, re.S)
    assert found, f"web/js/messages.js declares no {name} (Object.freeze({{...}}))"
    return re.findall(r"^\s*(\w+):", found.group(1), re.M)


def top_level_keys(source: str, start: int) -> list[str]:
    """The keys of the object literal that opens at ``source[start] == "{"`` (not of nested ones)."""
    depth, quote, top = 0, "", []
    for char in source[start:]:
        if quote:
            quote = "" if char == quote else quote
        elif char in "\"'`":
            quote = char
        elif char in "{([":
            depth += 1
            if depth == 1:
                continue
        elif char in "})]":
            depth -= 1
            if depth == 0:
                break
        if depth == 1 and not quote:
            top.append(char)
    return re.findall(r"(?:^|,)\s*(\w+)\s*:", "".join(top))


def handler_keys(source: str) -> set[str]:
    """Message types a file handles: the keys of every ``onMessages({...})``."""
    keys: set[str] = set()
    for call in re.finditer(r"onMessages\(\s*\{", source):
        keys.update(top_level_keys(source, call.end() - 1))
    return keys


def event_kinds_named(source: str) -> set[str]:
    """Event kinds a file names: ``event.kind === "x"``, ``[...].includes(event.kind)``, ``severityOf(v, "x")``."""
    named = set(re.findall(r'\b(?:event|msg)\.kind\s*[!=]==?\s*"(\w+)"', source))
    for listed in re.finditer(r"\[([^\]]*)\]\.includes\((?:event|msg)\.kind\)", source):
        named.update(re.findall(r'"(\w+)"', listed.group(1)))
    named.update(re.findall(r'severityOf\([^,()]+,\s*"(\w+)"\)', source))
    return named


def message_types_compared(source: str) -> set[str]:
    return set(re.findall(r'\b(?:msg|message)\.type\s*[!=]==?\s*"(\w+)"', source))


def test_the_dashboard_handles_or_ignores_every_message_type_and_names_no_other() -> None:
    sources = js_sources()
    vocabulary = sources["messages.js"]
    handled, ignored = set(_array(vocabulary, "HANDLED_TYPES")), set(_object_keys(vocabulary, "IGNORED_TYPES"))
    job_record = re.search(r'export const JOB_RECORD = "(\w+)"', vocabulary)
    assert job_record, "web/js/messages.js declares no JOB_RECORD"
    published = set(SCHEMA["message_types"])

    assert not handled & ignored, f"both handled and ignored: {sorted(handled & ignored)}"
    assert handled | ignored <= published, (
        f"the dashboard names types the schema lacks: {sorted((handled | ignored) - published)}"
    )
    assert published <= handled | ignored, (
        f"message types neither handled nor ignored by the dashboard: {sorted(published - handled - ignored)}: "
        "handle them in a page, or add them to IGNORED_TYPES in web/js/messages.js with the reason"
    )
    assert job_record.group(1) not in published, "the job record is the service's, not a run message"

    pages = {name: handler_keys(source) for name, source in sources.items()}
    used = set().union(*pages.values())
    for name, keys in pages.items():
        assert keys <= handled | {job_record.group(1)}, f"{name} handles types it may not: {sorted(keys - handled)}"
        compared = message_types_compared(source=sources[name])
        assert not compared, f"{name} compares msg.type by hand ({sorted(compared)}): give onMessages handlers"
    assert handled <= used, f"HANDLED_TYPES that no page handles: {sorted(handled - used)}"


def test_every_event_kind_and_severity_the_dashboard_names_is_in_the_schema() -> None:
    kinds, severities = set(SCHEMA["event_kinds"]), set(SCHEMA["event_kinds"].values())
    for name, source in js_sources().items():
        unknown = event_kinds_named(source) - kinds
        assert not unknown, f"web/js/{name} names event kinds the schema lacks: {sorted(unknown)}"
    notable = set(_array(js_sources()["messages.js"], "NOTABLE_SEVERITIES"))
    assert notable, "the event log marks no severity"
    assert notable <= severities, f"NOTABLE_SEVERITIES no event kind has: {sorted(notable - severities)}"


def test_the_source_checks_catch_what_the_dashboard_used_to_name() -> None:
    """The hard-coded list the event log had before it read the schema: two of its kinds do not exist."""
    before = (
        'const important = ["stuck", "needs_attention", "force_limit", "toppled", "reset_requested", '
        '"abort_requested", "reset"].includes(event.kind) || event.data?.to === "needs_attention";\n'
        'if (msg.type === "telemetry") handlers.onTelemetry(msg);\n'
        "new Stream(url, onMessages({ job: (msg) => { update(msg.job); }, telemetry: onTelemetry, tick: () => {} }));"
    )
    assert event_kinds_named(before) - set(SCHEMA["event_kinds"]) == {"needs_attention", "toppled"}
    assert message_types_compared(before) == {"telemetry"}
    assert handler_keys(before) == {"job", "telemetry", "tick"}


@pytest.mark.parametrize("public_read", [True, False])
def test_the_schema_is_published_without_a_token(tmp_path: Path, public_read: bool) -> None:
    settings = make_settings(tmp_path / "data", public_read=public_read)
    with TestClient(create_app(settings)) as client:
        response = client.get("/api/schemas/messages")
        assert response.status_code == 200, response.text
        assert response.json() == json.loads(json.dumps(message_schemas()))
        if not public_read:  # the rest of the API still asks for one
            assert client.get("/api/jobs").status_code == 401
