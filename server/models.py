"""The stored tables. Routes never return these: they return the ``*Public`` models of schemas.py."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import JSON, DateTime, Float, ForeignKey, Integer, String, Text, TypeDecorator
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


class UTCDateTime(TypeDecorator[datetime]):
    """Timezone-aware UTC datetimes on every backend (SQLite keeps no zone)."""

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.astimezone(UTC).replace(tzinfo=None)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        return value.replace(tzinfo=UTC) if value is not None else None


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    pass


class Job(Base):
    __tablename__ = "jobs"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    kind: Mapped[str] = mapped_column(String(16), index=True)
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    state: Mapped[str] = mapped_column(String(24), index=True)
    submitted_by: Mapped[str] = mapped_column(String(128))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    progress: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    exit_reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    exit_code: Mapped[int | None] = mapped_column(Integer, nullable=True)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    run_dir: Mapped[str] = mapped_column(Text)
    # The worker: its executor, process id and start time (a pid alone may be reused after a reboot).
    executor: Mapped[str] = mapped_column(String(32), default="local")
    worker_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    abort_requested_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    abort_requested_by: Mapped[str | None] = mapped_column(String(128), nullable=True)
    abort_stage: Mapped[int] = mapped_column(Integer, default=0)  # 0 none, 1 asked, 2 SIGTERM, 3 SIGKILL
    messages_offset: Mapped[int] = mapped_column(Integer, default=0)
    viser_port: Mapped[int | None] = mapped_column(Integer, nullable=True)  # the live 3D view, while it runs
    updated_at: Mapped[float] = mapped_column(Float, default=0.0)
    # An operator's reset of a stuck scraper, from its acceptance until the run reports it resumed.
    reset_requested_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    reset_requested_by: Mapped[str | None] = mapped_column(String(128), nullable=True)
    # A scraping job's robot, pinned at submission (a restart or a new configuration cannot move it):
    # name, kind, address, port and the digest of its configuration, never the configuration itself.
    robot_entry: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    # The robot this job holds while it runs, one job at a time (RobotLease); None: the simulation or no robot.
    robot: Mapped[str | None] = mapped_column(String(64), nullable=True, index=True)
    # Why a queued job has not started, when it is not only a free slot (its robot is busy).
    queue_reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    # What people find a run by: a name, the sample (vial) it scraped, free notes; set at submission,
    # editable by operators (each change is an event). Lengths: server/schemas.py (JOB_DETAIL_LIMITS).
    name: Mapped[str | None] = mapped_column(String(120), nullable=True, index=True)
    sample: Mapped[str | None] = mapped_column(String(64), nullable=True, index=True)
    notes: Mapped[str | None] = mapped_column(Text, nullable=True)
    # Every UPDATE of a job is a compare-and-set on this counter (SQLAlchemy raises StaleDataError
    # when another writer changed the row first): a claim, a transition or an operator's action has
    # exactly one winner, whichever service or request thread tries it.
    version: Mapped[int] = mapped_column(Integer, nullable=False, default=0, server_default="0")

    __mapper_args__ = {"version_id_col": version}  # noqa: RUF012  (SQLAlchemy's declarative form)


class JobEvent(Base):
    __tablename__ = "job_events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    kind: Mapped[str] = mapped_column(String(48))
    message: Mapped[str] = mapped_column(Text, default="")
    by: Mapped[str | None] = mapped_column(String(128), nullable=True)
    data: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)


class RobotLease(Base):
    """Which job holds a robot: set when the job is claimed, cleared when its run says it let go of
    the arm (at its end) or else when its worker's exit is recorded (server/jobs/leases.py).

    Claimed and released by compare-and-set on ``version`` in the job's own transaction, so of two
    supervisors that start two jobs for one robot at the same moment, one commits and the other's
    claim of the job is rolled back with it.
    """

    __tablename__ = "robot_leases"

    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    job_id: Mapped[str | None] = mapped_column(String(32), nullable=True)
    since: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    version: Mapped[int] = mapped_column(Integer, nullable=False, default=0, server_default="0")

    __mapper_args__ = {"version_id_col": version}  # noqa: RUF012  (SQLAlchemy's declarative form)
