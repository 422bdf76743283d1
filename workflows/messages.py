"""What a run says and what it is told: the one vocabulary between a run, its worker, the service,
telemetry, the CLI and (through the published schema) the dashboard.

Run -> supervisor (messages)::

    state      the run's state changed (starting, scraping, needs_attention, ...), with a reason
    event      something happened: ``kind`` is an :class:`EventKind`, each with a :class:`Severity`
    progress   how far the run is (a scraping run: region/pass; training: steps)
    telemetry  one control step of the arm: joints, tool pose, force, contact, goal
    powder     the powder map of the vial's wall, after every pass
    metrics    one record of the run's metrics over time (a pass; a training evaluation)
    heartbeat  the run is alive while it waits for an operator
    result     the job's end, once: its state, the reason and the summary

Supervisor -> run (commands): ``abort``, ``reset`` (the operator freed the stuck scraper by hand),
``heartbeat``.

On the wire each is one JSON object (one line of ``messages.jsonl`` / ``commands.jsonl``) with
``"v"`` (:data:`SCHEMA_VERSION`), ``"type"`` (or ``"cmd"``) and ``"t"`` (wall-clock seconds). In a
process, producers build the models below and sinks receive them; :func:`to_wire` and
:func:`parse_message` cross between the two. A message from a newer schema version is refused with
:class:`NewerSchemaVersion` (a clear error, never a guess); one from version 1 (before this module)
is read as it was meant.
"""

from __future__ import annotations

import time
from enum import StrEnum
from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

SCHEMA_VERSION = 2


class Severity(StrEnum):
    info = "info"
    warning = "warning"  # the run goes on, but a person should know (a force limit, a skipped retreat)
    error = "error"  # the run cannot go on without a person (stuck scraper, toppled vial)


class EventKind(StrEnum):
    """Every kind of event a run or the service records for a job."""

    # a scraping run
    tool_taken = "tool_taken"
    tool_returned = "tool_returned"
    vial_rotated = "vial_rotated"
    region_skipped = "region_skipped"
    force_limit = "force_limit"
    total_force_limit = "total_force_limit"
    stuck = "stuck"
    vial_toppled = "vial_toppled"
    fault_injected = "fault_injected"
    reset = "reset"
    abort = "abort"
    retreat_skipped = "retreat_skipped"
    command_ignored = "command_ignored"
    bad_command = "bad_command"
    powder_target_missed = "powder_target_missed"  # every region scraped, less powder recovered than asked
    policy_world_differs = "policy_world_differs"  # the run's scene is not the one its policy learnt in
    passes_cut = "passes_cut"  # every region scraped, but passes were cut by a force limit: not a clean success
    robot_fault = "robot_fault"  # the arm stopped itself (a reflex, a control error): a person looks
    robot_unreachable = "robot_unreachable"  # the connection to the arm is lost: a person looks
    # an evaluation
    episode_end = "episode_end"
    # the service, about the job
    submitted = "submitted"
    state = "state"
    worker_started = "worker_started"
    worker_exited = "worker_exited"
    reattached = "reattached"
    signal = "signal"
    abort_requested = "abort_requested"
    reset_requested = "reset_requested"
    reset_failed = "reset_failed"
    recording = "recording"
    unreadable_message = "unreadable_message"
    waiting = "waiting"  # a queued job waits for its robot (held by another job)
    robot_released = "robot_released"  # a job's worker has exited: its robot is free for the next job


# Every other kind is information.
_WARNINGS = {
    EventKind.force_limit,
    EventKind.total_force_limit,
    EventKind.fault_injected,
    EventKind.reset,
    EventKind.abort,
    EventKind.retreat_skipped,
    EventKind.bad_command,
    EventKind.powder_target_missed,
    EventKind.passes_cut,
    EventKind.policy_world_differs,
    EventKind.signal,
    EventKind.abort_requested,
    EventKind.reset_requested,
    EventKind.recording,
    EventKind.unreadable_message,
}
_ERRORS = {
    EventKind.stuck,
    EventKind.vial_toppled,
    EventKind.reset_failed,
    EventKind.robot_fault,
    EventKind.robot_unreachable,
}
SEVERITY: dict[EventKind, Severity] = {
    kind: Severity.error if kind in _ERRORS else Severity.warning if kind in _WARNINGS else Severity.info
    for kind in EventKind
}


class NewerSchemaVersion(ValueError):
    """A message written by a newer scrapelab than this one: upgrade this side."""


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True, frozen=True)

    v: int = SCHEMA_VERSION
    t: float = Field(default_factory=time.time, description="wall-clock time it was sent, in seconds")


class _AtPass(_Message):
    """Where in a scraping run (0-based region and pass); absent outside one."""

    region: int | None = None
    pass_index: int | None = Field(default=None, alias="pass")


class StateMessage(_AtPass):
    type: Literal["state"] = "state"
    state: str
    reason: str = ""


class EventMessage(_AtPass):
    type: Literal["event"] = "event"
    kind: EventKind
    message: str
    sim_time: float | None = None
    wall_time: float | None = None
    by: str | None = None
    data: dict[str, Any] = Field(default_factory=dict, description="what else the kind carries (force_n, ...)")

    @property
    def severity(self) -> Severity:
        return SEVERITY[self.kind]


class ProgressMessage(_AtPass):
    type: Literal["progress"] = "progress"
    # a scraping run (region and pass are inherited)
    regions: int | None = None
    passes: int | None = None
    powder_recovered: float | None = None
    # training
    state: str | None = None
    steps: int | None = None
    total_steps: int | None = None
    steps_per_s: float | None = None
    eta_s: float | None = None
    stage: str | None = None
    heartbeat: float | None = None
    seeds: dict[str, dict[str, Any]] | None = None


class TelemetryMessage(_AtPass):
    type: Literal["telemetry"] = "telemetry"
    step: int
    sim_time: float
    joints: list[float] = Field(description="the arm's 7 joint angles, rad")
    tcp: list[float] = Field(description="the tool's tip, m, in the world frame")
    tcp_orientation: list[float] = Field(description="the tool's orientation, quaternion x, y, z, w")
    force: list[float] = Field(description="the contact force on the tool, N")
    contact: bool
    goal: list[float]
    reward: float | None = None
    vial_rotation: float | None = None
    episode: int | None = None


class PowderMessage(_Message):
    type: Literal["powder"] = "powder"
    cells: list[list[float]] = Field(description="powder left per (sector, height) cell of the wall")


class MetricsMessage(_Message):
    type: Literal["metrics"] = "metrics"
    record: dict[str, Any]
    seed: str | None = None


class HeartbeatMessage(_Message):
    type: Literal["heartbeat"] = "heartbeat"
    state: str


class ResultMessage(_Message):
    type: Literal["result"] = "result"
    state: str = Field(description="how the job ended: succeeded, failed or aborted")
    reason: str
    summary: dict[str, Any] | None = None


Message = Annotated[
    StateMessage
    | EventMessage
    | ProgressMessage
    | TelemetryMessage
    | PowderMessage
    | MetricsMessage
    | HeartbeatMessage
    | ResultMessage,
    Field(discriminator="type"),
]
MESSAGE_TYPES: dict[str, type[_Message]] = {
    kind.model_fields["type"].default: kind for kind in get_args(get_args(Message)[0])
}


class CommandName(StrEnum):
    abort = "abort"  # end the run safely: retreat if possible, tool back
    reset = "reset"  # the operator freed the stuck scraper by hand: re-home, resume
    heartbeat = "heartbeat"  # the supervisor is alive


class Command(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)

    v: int = SCHEMA_VERSION
    cmd: CommandName
    by: str | None = None


_MESSAGE = TypeAdapter(Message)


# -- crossing the wire --------------------------------------------------------------------------
def to_wire(msg: _Message | Command) -> dict[str, Any]:
    """The JSON object sent for ``msg`` (unset optional fields left out)."""
    return msg.model_dump(mode="json", by_alias=True, exclude_none=True)


def _check_version(data: dict[str, Any], what: str) -> int:
    version = data.get("v", 1)
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise ValueError(f"{what} has no valid schema version 'v' (got {version!r})")
    if version > SCHEMA_VERSION:
        raise NewerSchemaVersion(
            f"{what} is of message schema version {version}, newer than this scrapelab's "
            f"{SCHEMA_VERSION}: upgrade scrapelab here to read it"
        )
    return version


def parse_message(data: Any) -> Message:
    """A message from its JSON object; raises :class:`NewerSchemaVersion` or ``ValueError`` saying
    what is wrong with it."""
    if not isinstance(data, dict):
        raise ValueError(f"a message is a JSON object, got {type(data).__name__}")
    kind = data.get("type")
    if kind not in MESSAGE_TYPES:
        raise ValueError(f"unknown message type {kind!r}: expected one of {sorted(MESSAGE_TYPES)}")
    if _check_version(data, f"a {kind} message") == 1:
        data = _from_version_1(data)
    try:
        return _MESSAGE.validate_python(data)
    except ValidationError as err:
        raise ValueError(f"not a valid {kind} message: {_first_error(err)}") from err


def parse_command(data: Any) -> Command:
    """A command from its JSON object; raises ``ValueError`` saying what is wrong with it."""
    if not isinstance(data, dict) or data.get("cmd") not in {c.value for c in CommandName}:
        shown = repr(data)[:80]
        raise ValueError(f"expected {{'cmd': one of {sorted(c.value for c in CommandName)}}}, got {shown}")
    _check_version(data, f"the {data['cmd']} command")
    try:
        return Command.model_validate(data)
    except ValidationError as err:
        raise ValueError(f"not a valid {data['cmd']} command: {_first_error(err)}") from err


def _first_error(err: ValidationError) -> str:
    first = err.errors()[0]
    loc = list(first["loc"])
    if loc and loc[0] in MESSAGE_TYPES:  # the union's tag, not a field
        loc = loc[1:]
    where = ".".join(str(part) for part in loc) or "the message"
    return f"{where}: {first['msg']}"


_V1_EVENT_FIELDS = frozenset({"v", "t", "type", "kind", "message", "region", "pass", "sim_time", "wall_time", "by"})


def _from_version_1(data: dict[str, Any]) -> dict[str, Any]:
    """Version 1 (untyped dicts): an event's own fields sat beside the common ones, and a scraping
    run's result carried only its summary (its state and reason inside)."""
    data = {**data, "v": SCHEMA_VERSION}
    if data["type"] == "event":
        extra = {k: v for k, v in data.items() if k not in _V1_EVENT_FIELDS}
        data = {k: v for k, v in data.items() if k not in extra}
        data["data"] = extra
    elif data["type"] == "result" and "state" not in data:
        summary = data.get("summary") or {}
        data["state"] = str(summary.get("state", "succeeded"))
        data["reason"] = str(summary.get("reason", ""))
    return data


# -- the published schema -----------------------------------------------------------------------
def message_schemas() -> dict[str, Any]:
    """The vocabulary as JSON Schema, for the service to publish (``/api/schemas/messages``)."""
    return {
        "version": SCHEMA_VERSION,
        "messages": _MESSAGE.json_schema(by_alias=True),
        "command": Command.model_json_schema(by_alias=True),
        "message_types": sorted(MESSAGE_TYPES),
        "event_kinds": {kind.value: SEVERITY[kind].value for kind in EventKind},
        "commands": [c.value for c in CommandName],
    }
