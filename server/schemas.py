"""What clients send (``*Create``) and get back (``*Public``); the tables of models.py stay inside."""

from __future__ import annotations

import unicodedata
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, StringConstraints, field_validator

from server.jobs.params import TrainParams
from server.models import Job, JobEvent
from server.telemetry import LiveViewers
from workflows.scraping.params import ScrapeParams
from workflows.training.evaluation import EvaluateParams


def _trimmed(value: Any) -> Any:
    """Surrounding whitespace dropped; an empty text is no text (null)."""
    if isinstance(value, str):
        value = value.strip()
        return value or None
    return value


JOB_DETAIL_LIMITS = {"name": 120, "sample": 64, "notes": 4000}  # the columns' lengths (server/models.py)
JobName = Annotated[
    Annotated[str, StringConstraints(max_length=JOB_DETAIL_LIMITS["name"])] | None,
    BeforeValidator(_trimmed),
    Field(description="What people call the run, e.g. 'vial 12, 2nd try'."),
]
JobSample = Annotated[
    Annotated[str, StringConstraints(max_length=JOB_DETAIL_LIMITS["sample"])] | None,
    BeforeValidator(_trimmed),
    Field(description="The sample or vial id the run is about."),
]
JobNotes = Annotated[
    Annotated[str, StringConstraints(max_length=JOB_DETAIL_LIMITS["notes"])] | None,
    BeforeValidator(_trimmed),
    Field(description="Free notes (several lines)."),
]


class _JobDetails(BaseModel):
    """A job's name, sample and notes: optional, length-limited, one line each but the notes."""

    model_config = ConfigDict(extra="forbid")

    name: JobName = None
    sample: JobSample = None
    notes: JobNotes = None

    @field_validator("name", "sample")
    @classmethod
    def _one_line(cls, value: str | None) -> str | None:
        # Control characters (Cc: \n, \r, \t, U+0085 among them) and line and paragraph separators
        # (Zl U+2028, Zp U+2029): each breaks a line somewhere the field is shown.
        if value is not None and any(unicodedata.category(char) in ("Cc", "Zl", "Zp") for char in value):
            raise ValueError(
                "must be one line: no line breaks (\\n, \\r, U+0085, U+2028, U+2029), tabs or other control "
                "characters; put several lines in the notes"
            )
        return value

    @field_validator("notes")
    @classmethod
    def _printable(cls, value: str | None) -> str | None:
        if value is not None and any((ord(char) < 32 and char not in "\n\t\r") or ord(char) == 127 for char in value):
            raise ValueError("must be text: control characters other than line breaks and tabs are refused")
        return value


class _Create(_JobDetails):
    pass


class TrainJobCreate(_Create):
    kind: Literal["train"]
    params: TrainParams = Field(default_factory=TrainParams)


class ScrapeJobCreate(_Create):
    kind: Literal["scrape"]
    params: ScrapeParams = Field(default_factory=ScrapeParams)


class EvaluateJobCreate(_Create):
    kind: Literal["evaluate"]
    params: EvaluateParams = Field(default_factory=EvaluateParams)


JobCreate = Annotated[TrainJobCreate | ScrapeJobCreate | EvaluateJobCreate, Field(discriminator="kind")]


class JobUpdate(_JobDetails):
    """What an operator may change of a job: any of name, sample and notes (null clears one)."""


class JobLinks(BaseModel):
    self: str
    events: str
    metrics: str
    files: str
    stream: str


class JobViewers(BaseModel):
    recording: str | None = Field(description="The Rerun recording (.rrd), once the job has written one.")
    rerun: str | None = Field(description="The Rerun web viewer on this job: live while it runs, then its recording.")
    viser: str | None = Field(description="The 3D view of a scraping run: live while it runs, then a replay.")


class JobRobot(BaseModel):
    """The robot a scraping job runs on, as it was when the job was submitted."""

    name: str = Field(description="'sim' (the built-in simulation) or a configured robot's name.")
    kind: Literal["sim", "franka"]
    address: str | None = Field(description="Host of the robot's control box; null for the simulation.")
    port: int | None = Field(description="Its libfranka command port; null for the simulation.")

    @classmethod
    def of(cls, job: Job) -> JobRobot | None:
        if job.robot_entry is None:  # a scraping job from before robots were configurable ran on the simulation
            return cls(name="sim", kind="sim", address=None, port=None) if job.kind == "scrape" else None
        return cls.model_validate({key: job.robot_entry.get(key) for key in ("name", "kind", "address", "port")})


class JobPublic(BaseModel):
    id: str
    kind: str
    state: str
    name: str | None = Field(default=None, description="What people call the run (null: not named).")
    sample: str | None = Field(default=None, description="The sample or vial id (null: not given).")
    notes: str | None = Field(default=None, description="Free notes.")
    params: dict[str, Any]
    submitted_by: str
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    duration_s: float | None = Field(description="Running time so far, or in all once it has ended.")
    progress: dict[str, Any]
    exit_reason: str | None
    exit_code: int | None
    result: dict[str, Any] | None
    abort_requested_by: str | None
    reset_requested_by: str | None = Field(
        default=None, description="Who asked to reset the stuck scraper, until the run has resumed."
    )
    heartbeat_at: datetime | None
    robot: JobRobot | None = Field(default=None, description="A scraping job's robot; null for other jobs.")
    queue_reason: str | None = Field(
        default=None,
        description="Why a queued job has not started beyond waiting for a free slot, e.g. "
        "'waiting for robot panda-1: busy with job <id>'; null otherwise.",
    )
    links: JobLinks
    viewers: JobViewers

    @classmethod
    def of(cls, job: Job, viewers: LiveViewers | None = None) -> JobPublic:
        duration = None
        if job.started_at is not None:
            end = job.finished_at or datetime.now(job.started_at.tzinfo)
            duration = round((end - job.started_at).total_seconds(), 3)
        base = f"/api/jobs/{job.id}"
        return cls(
            id=job.id,
            kind=job.kind,
            state=job.state,
            name=job.name,
            sample=job.sample,
            notes=job.notes,
            params=job.params,
            submitted_by=job.submitted_by,
            created_at=job.created_at,
            started_at=job.started_at,
            finished_at=job.finished_at,
            duration_s=duration,
            progress=job.progress or {},
            exit_reason=job.exit_reason,
            exit_code=job.exit_code,
            result=job.result,
            abort_requested_by=job.abort_requested_by,
            reset_requested_by=job.reset_requested_by,
            heartbeat_at=job.heartbeat_at,
            robot=JobRobot.of(job),
            queue_reason=job.queue_reason if job.state == "queued" else None,
            viewers=JobViewers.model_validate(
                viewers.links(job) if viewers is not None else {"recording": None, "rerun": None, "viser": None}
            ),
            links=JobLinks(
                self=base,
                events=f"{base}/events",
                metrics=f"{base}/metrics",
                files=f"{base}/files",
                stream=f"{base}/stream",
            ),
        )


class JobsPublic(BaseModel):
    items: list[JobPublic]
    count: int = Field(description="All jobs that match the filters (items holds one page of them).")


class JobEventPublic(BaseModel):
    id: int
    created_at: datetime
    kind: str
    message: str
    by: str | None
    data: dict[str, Any]

    @classmethod
    def of(cls, event: JobEvent) -> JobEventPublic:
        return cls(
            id=event.id,
            created_at=event.created_at,
            kind=event.kind,
            message=event.message,
            by=event.by,
            data=event.data,
        )


class JobFile(BaseModel):
    path: str
    size: int
    modified: datetime
    url: str


class NotificationsHealth(BaseModel):
    """The notifications of SCRAPELAB_NOTIFY_URLS since the service started."""

    configured: int = Field(description="How many notification URLs are set (0: none are sent).")
    targets: list[str] = Field(
        default_factory=list, description="Each URL as scheme://host:port only: nothing else of it."
    )
    sent: int = Field(description="Messages delivered (one per URL and run that needed attention or failed).")
    failed: int = Field(description="Messages given up after every try, or dropped because the queue was full.")
    pending: int = Field(description="Messages waiting to be sent or retried.")
    last_error: str | None = Field(description="The last failure, in words, secrets masked.")
    last_error_at: datetime | None


class Health(BaseModel):
    status: Literal["ok", "degraded"] = Field(description="degraded: see problems; the service still answers.")
    version: str
    schema_revision: str
    running_jobs: int
    max_concurrent_jobs: int
    supervisor: Literal["active", "standby", "stopped"] = Field(
        description="active: this service launches and follows jobs; standby: another one does (supervisor_holder), "
        "and this one takes over when it stops."
    )
    supervisor_holder: str | None = Field(default=None, description="For a standby: who supervises the store.")
    rerun_viewer: Literal["up", "down", "off"] = Field(description="The live Rerun viewer this service runs.")
    replays: int = Field(default=0, description="3D replays of finished runs running now (a process each).")
    max_replays: int = Field(default=4, description="How many may run at once (SCRAPELAB_MAX_REPLAYS).")
    notifications: NotificationsHealth | None = None
    problems: list[str] = Field(default_factory=list, description="What is wrong, in words, with what to do.")


class PolicyPublic(BaseModel):
    """A policy a scraping or evaluation job may name (``params.policy``): a shipped one, or one a
    finished training job made (each seed of an experiment, and its best)."""

    name: str = Field(
        description="What params.policy names: a shipped policy's name ('default' names the one marked default), "
        "'job:<id>' (a training run), 'job:<id>/seed:<n>' (an experiment's seed) or 'job:<id>/best'."
    )
    description: str = Field(description="What the policy learnt, and how it behaves.")
    default: bool = Field(description="Whether 'default' names this one.")
    source: Literal["shipped", "training"] = Field(default="shipped", description="Shipped, or made by a training job.")
    job_id: str | None = Field(default=None, description="The training job that made it.")
    job_name: str | None = Field(default=None, description="That job's name.")
    seed: int | None = Field(default=None, description="The seed of an experiment it is (for best: the best one).")
    best: bool = Field(default=False, description="Whether it names an experiment's best seed (by final evaluation).")
    final_success: float | None = Field(
        default=None,
        description="Its success rate, 0 to 1: on fresh episodes where its run measured the kept policy "
        "(eval.final_episodes), else its last evaluation's.",
    )
    world: dict[str, Any] = Field(
        default_factory=dict,
        description="The world it learnt in (its env_kwargs: vial, scraper, powder, reward): a scraping run or "
        "an evaluation of it takes these where its own params leave them out (deep-merged).",
    )


class RobotPublic(BaseModel):
    """A robot scraping jobs may name (``params.robot``), and what it is doing now."""

    name: str = Field(description="What a scraping job's params.robot names.")
    kind: Literal["sim", "franka"] = Field(description="sim: the built-in simulation, one per job; franka: an arm.")
    address: str | None = Field(description="Host of the robot's control box; null for the simulation.")
    port: int | None = Field(description="The port its reachability is probed on (libfranka's 1337 by default).")
    state: Literal["idle", "busy", "unreachable"] = Field(
        description="busy: a job holds it (job_id); unreachable: no TCP connection to its port within 0.5 s "
        "(reason); the simulation is always idle, as it runs any number of jobs at once."
    )
    job_id: str | None = Field(default=None, description="The job that holds a busy robot.")
    queued: int = Field(default=0, description="Jobs waiting for this robot (0 for the simulation: it never waits).")
    reason: str | None = Field(default=None, description="Why an unreachable robot is taken to be so.")
    node: str | None = Field(
        default=None,
        description="On a Ray cluster (SCRAPELAB_EXECUTOR=ray): the node that holds the robot (its resource "
        "robot:<name>), as id@address; null on the local executor, for the simulation, or when no node holds it.",
    )
    node_connected: bool | None = Field(
        default=None, description="Whether that node is connected to the cluster (false: lost); null without one."
    )


class Me(BaseModel):
    who: str
    role: Literal["viewer", "operator", "admin"]
    can_write: bool


class Problem(BaseModel):
    detail: str
