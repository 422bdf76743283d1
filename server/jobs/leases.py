"""Which job holds each robot: never two writers on one arm.

A job that names a robot (``Job.robot``) holds its ``RobotLease`` from the transaction that claims
it (queued -> running) to the one that records its end, where its run reports that it has let go
of the arm (``robot_released`` in its exit record), else to the one that records its worker's exit;
a restart of the service in between included. Both are compare-and-set on the lease's version
inside the job's own transaction: of two supervisors that claim two jobs for one robot at the same
moment, one commits, and the other's commit fails whole (its job stays queued).
"""

from __future__ import annotations

from collections.abc import Mapping

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.models import Job, RobotLease, utcnow


def holders(session: Session) -> dict[str, str]:
    """Robot name -> the job that holds it, for every robot held now."""
    rows = session.execute(select(RobotLease.name, RobotLease.job_id).where(RobotLease.job_id.is_not(None))).all()
    return {name: job_id for name, job_id in rows if job_id is not None}


def claim(session: Session, job: Job) -> str | None:
    """Take ``job``'s robot for it, to be committed with its claim; the holder's id if it is busy."""
    assert job.robot is not None, "only a job that names a robot claims one"
    lease = session.get(RobotLease, job.robot)
    if lease is None:  # its first job: a concurrent first claim fails on the primary key
        session.add(RobotLease(name=job.robot, job_id=job.id, since=utcnow()))
        return None
    if lease.job_id is not None and lease.job_id != job.id:
        return lease.job_id
    lease.job_id, lease.since = job.id, utcnow()
    return None


def release(session: Session, job: Job) -> bool:
    """Free ``job``'s robot if it holds it (to be committed with the record of its worker's exit)."""
    if job.robot is None:
        return False
    lease = session.get(RobotLease, job.robot)
    if lease is None or lease.job_id != job.id:
        return False
    lease.job_id, lease.since = None, None
    return True


def waiting_reason(robot: str, holder: str | None) -> str | None:
    """What a queued job for ``robot`` says while it waits (None: it waits for a free slot only)."""
    return f"waiting for robot {robot}: busy with job {holder}" if holder is not None else None


def expected_reasons(queued: Mapping[str, str], held: Mapping[str, str]) -> dict[str, str | None]:
    """Queued job id -> its waiting reason, given each job's robot (``queued``) and the holders."""
    return {job_id: waiting_reason(robot, held.get(robot)) for job_id, robot in queued.items()}
