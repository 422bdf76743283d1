"""Job records and their events in the database: every change of state is one event."""

from __future__ import annotations

import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sqlalchemy import func, select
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
) -> Job:
    """A queued job; ``robot`` names the robot it holds while it runs (None: none, or the simulation),
    ``robot_entry`` the robot it runs on, pinned (name, kind, address, port, digest)."""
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


def list_jobs(
    session: Session, kind: str | None = None, state: str | None = None, limit: int = 100, offset: int = 0
) -> tuple[Sequence[Job], int]:
    query = select(Job)
    count = select(func.count()).select_from(Job)
    if kind is not None:
        query, count = query.where(Job.kind == kind), count.where(Job.kind == kind)
    if state is not None:
        query, count = query.where(Job.state == state), count.where(Job.state == state)
    jobs = session.scalars(query.order_by(Job.created_at.desc(), Job.id).limit(limit).offset(offset)).all()
    return jobs, int(session.scalar(count) or 0)


def list_events(session: Session, job_id: str, after: int = 0, limit: int = 1000) -> Sequence[JobEvent]:
    query = select(JobEvent).where(JobEvent.job_id == job_id, JobEvent.id > after).order_by(JobEvent.id).limit(limit)
    return session.scalars(query).all()
