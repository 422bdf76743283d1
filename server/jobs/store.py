"""Job records and their events in the database: every change of state is one event."""

from __future__ import annotations

import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy import ColumnElement, func, or_, select
from sqlalchemy.orm import Session

from server.jobs.states import TERMINAL, JobState, check_transition
from server.models import Job, JobEvent, utcnow


def new_job_id() -> str:
    return uuid.uuid4().hex[:12]


def create_job(
    session: Session,
    kind: str,
    params: dict[str, Any],
    submitted_by: str,
    jobs_dir: Path,
    job_id: str | None = None,
    robot: str | None = None,
    robot_entry: dict[str, Any] | None = None,
    details: dict[str, str | None] | None = None,
) -> Job:
    """A queued job; ``robot`` names the robot it holds while it runs (None: none, or the simulation),
    ``robot_entry`` the robot it runs on, pinned (name, kind, address, port, digest); ``details``
    its name, sample and notes."""
    job_id = job_id or new_job_id()
    job = Job(
        id=job_id,
        kind=kind,
        params=params,
        state=JobState.queued.value,
        submitted_by=submitted_by,
        created_at=utcnow(),
        progress={},
        run_dir=str(jobs_dir / job_id),
        abort_stage=0,
        messages_offset=0,
        updated_at=time.time(),
        robot=robot,
        robot_entry=robot_entry,
        **{key: value for key, value in (details or {}).items() if key in JOB_DETAILS},
    )
    session.add(job)
    session.flush()
    add_event(session, job, "submitted", f"{kind} job submitted", by=submitted_by)
    return job


def add_event(
    session: Session, job: Job, kind: str, message: str = "", by: str | None = None, data: dict[str, Any] | None = None
) -> JobEvent:
    event = JobEvent(job_id=job.id, created_at=utcnow(), kind=kind, message=message, by=by, data=data or {})
    session.add(event)
    job.updated_at = time.time()
    return event


def transition(session: Session, job: Job, new: JobState, reason: str = "", by: str | None = None) -> None:
    """Move ``job`` to ``new`` (raises IllegalTransition); a terminal state records its reason once."""
    current = JobState(job.state)
    check_transition(current, new)
    job.state = new.value
    now = utcnow()
    if new is JobState.running and job.started_at is None:
        job.started_at = now
    if new in TERMINAL:
        job.finished_at = now
        job.exit_reason = reason
    add_event(session, job, "state", reason or new.value, by=by, data={"from": current.value, "to": new.value})


JOB_DETAILS = ("name", "sample", "notes")


def change_details(session: Session, job: Job, changes: dict[str, str | None], by: str) -> dict[str, Any]:
    """Set the job's name, sample or notes; one event says who changed what. Returns the changes
    made (field: {from, to}), empty when every value was already so (and then no event)."""
    made = {}
    for key, value in changes.items():
        if key not in JOB_DETAILS:
            raise ValueError(f"{key!r} is not a job detail: {', '.join(JOB_DETAILS)}")
        old = getattr(job, key)
        if old != value:
            made[key] = {"from": old, "to": value}
            setattr(job, key, value)
    if made:
        words = "; ".join(f"{key} {_quoted(diff['from'])} → {_quoted(diff['to'])}" for key, diff in made.items())
        add_event(session, job, "details_changed", f"{by} changed {words}", by=by, data={"changes": made})
    return made


def _quoted(value: str | None, limit: int = 60) -> str:
    if value is None:
        return "(none)"
    return repr(value if len(value) <= limit else value[: limit - 1] + "…")


@dataclass(frozen=True)
class JobFilter:
    """Which jobs a list shows: all that match every given criterion (None: any)."""

    kinds: tuple[str, ...] = ()
    states: tuple[str, ...] = ()
    q: str | None = None  # in the name, sample, notes or id, case-insensitively
    name: str | None = None  # a part of the name, case-insensitively
    sample: str | None = None  # a part of the sample id, case-insensitively
    since: datetime | None = None  # submitted at or after
    until: datetime | None = None  # submitted before or at

    def conditions(self) -> list[ColumnElement[bool]]:
        found: list[ColumnElement[bool]] = []
        if self.kinds:
            found.append(Job.kind.in_(self.kinds))
        if self.states:
            found.append(Job.state.in_(self.states))
        if self.q:
            found.append(or_(*(_contains(column, self.q) for column in (Job.name, Job.sample, Job.notes, Job.id))))
        if self.name:
            found.append(_contains(Job.name, self.name))
        if self.sample:
            found.append(_contains(Job.sample, self.sample))
        if self.since is not None:
            found.append(Job.created_at >= self.since)
        if self.until is not None:
            found.append(Job.created_at <= self.until)
        return found


def _contains(column: Any, text: str) -> ColumnElement[bool]:
    """``column`` holds ``text``, any case; ``%`` and ``_`` in it are themselves, not wildcards."""
    escaped = text.lower().replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
    return func.lower(column).like(f"%{escaped}%", escape="\\")


def list_jobs(
    session: Session, where: JobFilter | None = None, limit: int = 100, offset: int = 0
) -> tuple[Sequence[Job], int]:
    conditions = (where or JobFilter()).conditions()
    query = select(Job).where(*conditions)
    count = select(func.count()).select_from(Job).where(*conditions)
    jobs = session.scalars(query.order_by(Job.created_at.desc(), Job.id).limit(limit).offset(offset)).all()
    return jobs, int(session.scalar(count) or 0)


def list_events(session: Session, job_id: str, after: int = 0, limit: int = 1000) -> Sequence[JobEvent]:
    query = select(JobEvent).where(JobEvent.job_id == job_id, JobEvent.id > after).order_by(JobEvent.id).limit(limit)
    return session.scalars(query).all()
