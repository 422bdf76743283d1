"""What clients send (``*Create``) and get back (``*Public``); the tables of models.py stay inside."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from server.jobs.params import TrainParams
from server.models import Job, JobEvent
from server.telemetry import LiveViewers
from workflows.scraping.params import ScrapeParams
from workflows.training.evaluation import EvaluateParams


class _Create(BaseModel):
    model_config = ConfigDict(extra="forbid")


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


class JobPublic(BaseModel):
    id: str
    kind: str
    state: str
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
    problems: list[str] = Field(default_factory=list, description="What is wrong, in words, with what to do.")


class Me(BaseModel):
    who: str
    role: Literal["viewer", "operator", "admin"]
    can_write: bool


class Problem(BaseModel):
    detail: str
