"""The robots a scraping job may name: the built-in simulation, and the Franka robots configured in
``SCRAPELAB_ROBOTS``, validated at start-up; and whether each answers on its network port.

``SCRAPELAB_ROBOTS`` is inline JSON (a value that starts with ``[`` or ``{``) or the path of a
YAML or JSON file. Either holds a list of entries, or a mapping with the list under ``robots``::

    robots:
      - name: panda-1
        kind: franka
        address: 172.16.0.2        # the robot's control box (FCI)
        port: 1337                  # only where GET /api/robots probes it (libfranka's, the default)
        config: {...}               # the driver's own settings, validated by its FrankaConfig

A robot drives one job at a time (server/jobs/leases.py); the simulation, one per job, any number.
The driver always connects to libfranka's port 1337, whatever ``port`` says, so an address is one
arm: two entries for one address are refused, whatever their ports.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import ipaddress
import json
import re
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

SIM = "sim"
FRANKA_COMMAND_PORT = 1337  # libfranka's command connection to the control box
ROBOT_NAME = r"^[a-z0-9][a-z0-9_-]{0,31}$"
_HOST_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")
SETTING = "SCRAPELAB_ROBOTS"


class RobotEntry(BaseModel):
    """One entry of ``SCRAPELAB_ROBOTS``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: Annotated[str, Field(pattern=ROBOT_NAME, description="How jobs name it: lower case, digits, - and _.")]
    kind: Literal["franka"]
    address: Annotated[str, Field(min_length=1, max_length=253, description="Host name or IP of its control box.")]
    port: Annotated[
        int,
        Field(
            ge=1,
            le=65_535,
            description="Where GET /api/robots probes it; the driver always connects to libfranka's 1337.",
        ),
    ] = FRANKA_COMMAND_PORT
    config: dict[str, Any] = Field(default_factory=dict, description="The driver's settings (FrankaConfig).")

    @field_validator("name")
    @classmethod
    def _not_the_simulation(cls, value: str) -> str:
        if value == SIM:
            raise ValueError("'sim' is the built-in simulation: give this robot another name")
        return value

    @field_validator("address")
    @classmethod
    def _a_host(cls, value: str) -> str:
        value = value.strip()  # a stray space in a YAML file is a slip, not another host
        try:
            ip = ipaddress.ip_address(value)
        except ValueError:
            if not all(_HOST_LABEL.fullmatch(label) for label in value.split(".")):
                raise ValueError(
                    f"{value!r} is not a host name or an IP address (give the port as port:, no scheme or path)"
                ) from None
            return value
        if ip.is_unspecified or ip.is_multicast:
            raise ValueError(f"{value} is not the address of one machine: give the robot's control box")
        return value


@dataclass(frozen=True)
class Robot:
    """A robot as jobs see it; ``config`` (which may hold secrets) goes to its worker only."""

    name: str
    kind: Literal["sim", "franka"]
    address: str | None = None
    port: int | None = None
    config: Mapping[str, Any] = field(default_factory=dict)

    @property
    def exclusive(self) -> bool:
        """One job at a time (a real arm); the simulation is built anew for each job."""
        return self.kind != SIM

    def public(self) -> dict[str, Any]:
        return {"name": self.name, "kind": self.kind, "address": self.address, "port": self.port}

    def for_worker(self) -> dict[str, Any]:
        return {**self.public(), "config": dict(self.config)}

    def digest(self) -> str:
        """Of everything the worker gets: a job submitted for it starts only while this is unchanged."""
        text = json.dumps(self.for_worker(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


SIM_ROBOT = Robot(name=SIM, kind="sim")


class UnknownRobot(LookupError):
    pass


class RobotRegistry:
    """The robots this service knows, ``sim`` first, in the order they were configured."""

    def __init__(self, robots: list[Robot]) -> None:
        self._robots = {SIM: SIM_ROBOT, **{robot.name: robot for robot in robots}}

    def __iter__(self) -> Iterator[Robot]:
        return iter(self._robots.values())

    def __len__(self) -> int:
        return len(self._robots)

    def get(self, name: str) -> Robot | None:
        return self._robots.get(name)

    def resolve(self, name: str) -> Robot:
        robot = self._robots.get(name)
        if robot is None:
            known = ", ".join(f"'{known}'" for known in self._robots)
            raise UnknownRobot(
                f"no robot {name!r} is configured: known robots are {known} (GET /api/robots; "
                f"the service's robots are set by {SETTING})"
            )
        return robot


def load_robots(value: str) -> RobotRegistry:
    """The registry of ``SCRAPELAB_ROBOTS`` (inline JSON, or a YAML/JSON file's path); raises
    ValueError naming the robot and the field of what it refuses, never quoting a value."""
    text = value.strip()
    if not text:
        return RobotRegistry([])
    if text.startswith(("[", "{")):
        where = f"{SETTING} (inline JSON)"
        try:
            document = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"{where} is not valid JSON: {err.msg} at line {err.lineno}, column {err.colno}") from None
    else:
        document, where = _read_file(Path(text).expanduser())
    entries = document.get("robots") if isinstance(document, dict) and set(document) == {"robots"} else document
    if not isinstance(entries, list):
        raise ValueError(f"{where} must be a list of robots, or a mapping with the list under 'robots'")
    robots = [_robot(entry, index, where) for index, entry in enumerate(entries)]
    _refuse_duplicates(robots, where)
    return RobotRegistry(_validate_franka_configs(robots, where))


def _read_file(path: Path) -> tuple[Any, str]:
    import yaml

    where = f"{SETTING} file {path}"
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        reason = err.strerror if isinstance(err, OSError) else "not a text file"
        raise ValueError(
            f"cannot read the {where}: {reason} (give the path of a YAML or JSON file, or inline JSON)"
        ) from None
    try:
        return yaml.safe_load(text), where  # YAML 1.1 reads JSON too
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ValueError(f"the {where} is not valid YAML or JSON{at}") from None


def _robot(entry: Any, index: int, where: str) -> Robot:
    label = f"robot {entry.get('name')!r}" if isinstance(entry, dict) and isinstance(entry.get("name"), str) else ""
    label = f"{label} (entry {index + 1})" if label else f"entry {index + 1}"
    try:
        parsed = RobotEntry.model_validate(entry)
    except ValidationError as err:
        raise ValueError(f"{where}: {label}: {_problems(err)}") from None
    return Robot(name=parsed.name, kind=parsed.kind, address=parsed.address, port=parsed.port, config=parsed.config)


def _problems(err: ValidationError, prefix: str = "") -> str:
    """Each error as ``field: message``, without the input (a config may hold secrets)."""
    parts = []
    for error in err.errors(include_input=False, include_url=False):
        loc = ".".join(str(part) for part in (prefix, *error["loc"]) if part != "")
        message = error["msg"].removeprefix("Value error, ")
        parts.append(f"{loc}: {message}" if loc else message)
    return "; ".join(parts)


def arm_of(address: str) -> str:
    """The physical arm an address names: an IP in its canonical form (an IPv4-mapped IPv6 one as
    IPv4), a host name in lower case, surrounding whitespace dropped."""
    text = address.strip()
    try:
        ip = ipaddress.ip_address(text)
    except ValueError:
        return text.lower()
    mapped = getattr(ip, "ipv4_mapped", None)
    return str(mapped or ip)


def _refuse_duplicates(robots: list[Robot], where: str) -> None:
    names: dict[str, int] = {}
    arms: dict[str, Robot] = {}
    for robot in robots:
        names[robot.name] = names.get(robot.name, 0) + 1
        if robot.address is None:
            continue  # a simulation: nothing physical to share
        arm = arm_of(robot.address)
        other = arms.get(arm)
        if other is not None and other.name != robot.name:
            # The driver connects to libfranka's port 1337 whatever ``port`` says: two names for one
            # arm would let two jobs drive it at once.
            raise ValueError(
                f"{where}: robots {other.name!r} and {robot.name!r} are one arm, at {arm} (the driver always "
                f"connects to libfranka's port {FRANKA_COMMAND_PORT}; port is only where GET /api/robots probes "
                "it): give each arm one entry"
            )
        arms.setdefault(arm, robot)
    twice = sorted(name for name, count in names.items() if count > 1)
    if twice:
        raise ValueError(f"{where}: robot names {twice} are given more than once: give each robot one entry")


def _validate_franka_configs(robots: list[Robot], where: str) -> list[Robot]:
    """Each Franka's ``config`` by the driver's own model (``FrankaConfig``, with the entry's address),
    imported only when a Franka is configured; the validated config, defaults filled in, replaces the
    one given."""
    frankas = [robot for robot in robots if robot.kind == "franka"]
    if not frankas:
        return robots
    try:
        from workflows.robots.franka.config import FrankaConfig
    except ImportError as err:
        names = ", ".join(robot.name for robot in frankas)
        raise ValueError(
            f"{where} names Franka robots ({names}), but the Franka driver cannot be loaded ({err}): "
            "install it (pip install -e '.[franka]') or remove those robots"
        ) from None
    for index, robot in enumerate(robots):
        if robot.kind != "franka":
            continue
        if "address" in robot.config:
            raise ValueError(
                f"{where}: robot {robot.name!r}: config.address: give the address once, as the robot's address"
            )
        try:
            config = FrankaConfig.model_validate({**robot.config, "address": robot.address})
        except ValidationError as err:
            raise ValueError(f"{where}: robot {robot.name!r}: {_problems(err, 'config')}") from None
        robots[index] = Robot(
            name=robot.name,
            kind=robot.kind,
            address=robot.address,
            port=robot.port,
            config=config.model_dump(mode="json"),
        )
    return robots


@dataclass
class _Probe:
    expires: float
    task: asyncio.Task[str | None]


class RobotProbe:
    """Whether a robot answers: a TCP connection to its command port within ``timeout_s`` (nothing
    is sent), each answer kept for ``ttl_s`` so that many dashboards cost the robot one probe."""

    def __init__(self, timeout_s: float = 0.5, ttl_s: float = 2.0) -> None:
        assert 0 < timeout_s <= 0.5, "the probe must stay short: a slow robot must not slow GET /api/robots"
        self.timeout_s = timeout_s
        self.ttl_s = ttl_s
        self._probes: dict[tuple[str, int], _Probe] = {}

    async def unreachable(self, robot: Robot) -> str | None:
        """None when it answers (the simulation always does), else why not."""
        if robot.address is None or robot.port is None:
            return None
        key = (robot.address, robot.port)
        now = time.monotonic()
        probe = self._probes.get(key)
        if probe is None or (probe.task.done() and probe.expires < now):
            probe = self._probes[key] = _Probe(now + self.ttl_s, asyncio.create_task(self._connect(*key)))
        return await asyncio.shield(probe.task)

    async def _connect(self, host: str, port: int) -> str | None:
        try:
            _reader, writer = await asyncio.wait_for(asyncio.open_connection(host, port), self.timeout_s)
        except TimeoutError:
            return f"no answer from {host}:{port} within {self.timeout_s} s"
        except OSError as err:
            return f"{host}:{port}: {err.strerror or err}"
        writer.close()
        with contextlib.suppress(TimeoutError, OSError):
            await asyncio.wait_for(writer.wait_closed(), self.timeout_s)
        return None
