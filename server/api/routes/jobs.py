from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import shutil
from collections.abc import AsyncIterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, RedirectResponse, Response
from fastapi.sse import EventSourceResponse, ServerSentEvent
from sqlalchemy.exc import OperationalError, SQLAlchemyError

from server.api.deps import OperatorDep, SessionDep, SettingsDep, SupervisorDep, ViewerDep
from server.api.errors import SUBMIT_ERRORS, storage_error
from server.api.responses import AUTH, CONFLICT, NOT_FOUND, UNAVAILABLE
from server.auth import ANONYMOUS
from server.jobs import channel, trained_policies
from server.jobs.broadcast import ALL_JOBS
from server.jobs.metrics import job_metrics
from server.jobs.params import JobKind, PolicyRefError, TrainedPolicyRef, validate_params
from server.jobs.states import ACTIVE, TERMINAL, IllegalTransition, JobState
from server.jobs.store import JOB_DETAILS, JobFilter, create_job, list_events, list_jobs
from server.models import Job
from server.robots import UnknownRobot
from server.schemas import JobCreate, JobEventPublic, JobFile, JobPublic, JobsPublic, JobUpdate
from server.telemetry import RECORDING

router = APIRouter(prefix="/jobs", tags=["jobs"], responses=AUTH)
logger = logging.getLogger("scrapelab.server")


def get_job(session: SessionDep, job_id: str) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no job {job_id!r}: list jobs with GET /api/jobs")
    return job


@router.post("", status_code=status.HTTP_201_CREATED, responses=SUBMIT_ERRORS)
def submit_job(
    request: Request,
    body: JobCreate,
    session: SessionDep,
    settings: SettingsDep,
    supervisor: SupervisorDep,
    who: OperatorDep,
) -> JobPublic:
    """Submit a training, scraping or evaluation job; it is queued and starts when a slot is free."""

    def policy_of(ref: TrainedPolicyRef) -> Path | str:
        return trained_policies.resolve(session, ref)

    kind = JobKind(body.kind)
    try:
        # What the client gave (unset fields left out): its policy's world fills them before the defaults do.
        given = body.params.model_dump(mode="json", by_alias=True, exclude_unset=True)
        public, worker = validate_params(kind, given, policy_of)
        robot = settings.robot_registry.resolve(str(public["robot"])) if kind is JobKind.scrape else None
    except (PolicyRefError, UnknownRobot) as err:
        field = err.field if isinstance(err, PolicyRefError) else "robot"
        raise RequestValidationError(
            [{"loc": ["body", "params", field], "msg": str(err), "type": "value_error"}]
        ) from err
    run_dir = None
    try:  # the job whole (its row, its events, its job.json) or nothing of it
        # The robot is pinned now (name, address, the digest of its configuration; the configuration
        # itself goes to the worker's job.json only): a restart or a new configuration cannot move the job.
        pinned = {**robot.public(), "digest": robot.digest()} if robot is not None else None
        exclusive = robot.name if robot is not None and robot.exclusive else None
        job = create_job(
            session,
            kind.value,
            public,
            who.who,
            settings.jobs_dir.resolve(),
            robot=exclusive,
            robot_entry=pinned,
            details=body.model_dump(include=set(JOB_DETAILS)),
        )
        run_dir = Path(job.run_dir)
        channel.write_job_file(run_dir, job.id, job.kind, worker, robot.for_worker() if robot else None)
        session.commit()
    except (OSError, OperationalError) as err:
        with contextlib.suppress(SQLAlchemyError):
            session.rollback()
        if run_dir is not None:
            shutil.rmtree(run_dir, ignore_errors=True)
        refusal = storage_error(err, str(settings.data_dir.resolve()))
        logger.warning("a %s job was not submitted (%d): %s", kind.value, refusal.status_code, err)
        raise refusal from err
    supervisor.wake()
    return JobPublic.of(job, request.app.state.viewers)


def _query_error(field: str, message: str, value: Any = None) -> RequestValidationError:
    problem = {"loc": ["query", field], "msg": message, "type": "value_error"}
    if value is not None and len(str(value)) <= 200:
        problem["input"] = value
    return RequestValidationError([problem])


def _choices(field: str, given: list[str] | None, allowed: type[JobKind] | type[JobState]) -> tuple[str, ...]:
    """Each value of a repeated (or comma-separated) filter, checked against ``allowed``."""
    values = [part.strip() for item in given or [] for part in item.split(",") if part.strip()]
    names = [member.value for member in allowed]
    for value in values:
        if value not in names:
            raise _query_error(field, f"{field} must be one or several of {', '.join(names)}, not {value!r}", value)
    return tuple(dict.fromkeys(values))


def _moment(field: str, value: str | None) -> datetime | None:
    """An ISO 8601 date and time with its time zone; a 422 that says what to write otherwise."""
    if value is None or not value.strip():
        return None
    example = "e.g. 2026-05-01T08:00:00Z or 2026-05-01T10:00:00+02:00"
    try:
        moment = datetime.fromisoformat(value.strip())
    except ValueError as err:
        message = f"{field} must be an ISO 8601 date and time with its time zone, {example}"
        raise _query_error(field, message, value) from err
    if moment.tzinfo is None or moment.utcoffset() is None:
        raise _query_error(
            field, f"{field} must say its time zone (Z for UTC, or an offset such as +02:00), {example}", value
        )
    return moment.astimezone(UTC)


@router.get("", response_model=JobsPublic)
async def read_jobs(
    request: Request,
    session: SessionDep,
    _: ViewerDep,
    kind: Annotated[
        list[str] | None, Query(description="train, scrape or evaluate; repeat (or comma-separate) for several.")
    ] = None,
    state: Annotated[
        list[str] | None, Query(description="A job state; repeat (or comma-separate) for several.")
    ] = None,
    q: Annotated[
        str | None, Query(max_length=200, description="Text in the name, sample, notes or id (any case).")
    ] = None,
    name: Annotated[str | None, Query(max_length=200, description="Text in the name (any case).")] = None,
    sample: Annotated[str | None, Query(max_length=200, description="Text in the sample id (any case).")] = None,
    since: Annotated[
        str | None,
        Query(
            max_length=64, description="Submitted at or after: ISO 8601 with a time zone, e.g. 2026-05-01T08:00:00Z."
        ),
    ] = None,
    until: Annotated[
        str | None, Query(max_length=64, description="Submitted at or before: ISO 8601 with a time zone.")
    ] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=2**31)] = 0,
) -> Response:
    """Jobs, newest first, filtered by kind, state, text, name, sample and submission time."""
    where = JobFilter(
        kinds=_choices("kind", kind, JobKind),
        states=_choices("state", state, JobState),
        q=(q or "").strip() or None,
        name=(name or "").strip() or None,
        sample=(sample or "").strip() or None,
        since=_moment("since", since),
        until=_moment("until", until),
    )
    if where.since is not None and where.until is not None and where.since > where.until:
        raise _query_error("until", "until is before since: swap them, or widen the range")

    def render() -> bytes:
        jobs, count = list_jobs(session, where, limit=limit, offset=offset)
        return (
            JobsPublic(items=[JobPublic.of(job, request.app.state.viewers) for job in jobs], count=count)
            .model_dump_json()
            .encode()
        )

    body = request.app.state.response_cache.get_or_render(("jobs", where, limit, offset), render)
    return Response(body, media_type="application/json")


@router.get("/{job_id}", response_model=JobPublic, responses=NOT_FOUND)
async def read_job(request: Request, session: SessionDep, _: ViewerDep, job_id: str) -> Response:
    """One job."""

    def render() -> bytes:
        return JobPublic.of(get_job(session, job_id), request.app.state.viewers).model_dump_json().encode()

    body = request.app.state.response_cache.get_or_render(("job", job_id), render)
    return Response(body, media_type="application/json")


@router.patch("/{job_id}", responses={**NOT_FOUND, **UNAVAILABLE})
def update_job(
    request: Request, session: SessionDep, supervisor: SupervisorDep, who: OperatorDep, job_id: str, body: JobUpdate
) -> JobPublic:
    """Change a job's name, sample or notes (those sent; null clears one); each change is an event."""
    changes = body.model_dump(include=body.model_fields_set)
    if not changes:
        raise RequestValidationError(
            [{"loc": ["body"], "msg": f"send at least one of {', '.join(JOB_DETAILS)}", "type": "value_error"}]
        )
    get_job(session, job_id)
    return JobPublic.of(supervisor.change_details(job_id, changes, who.who), request.app.state.viewers)


@router.post("/{job_id}/abort", responses={**NOT_FOUND, **CONFLICT, **UNAVAILABLE})
def abort_job(
    request: Request, session: SessionDep, supervisor: SupervisorDep, who: OperatorDep, job_id: str
) -> JobPublic:
    """Abort: stop cooperatively, then SIGTERM, then SIGKILL the worker's processes."""
    get_job(session, job_id)
    return JobPublic.of(supervisor.abort(job_id, who.who), request.app.state.viewers)


@router.post("/{job_id}/reset", responses={**NOT_FOUND, **CONFLICT, **UNAVAILABLE})
def reset_job(
    request: Request, session: SessionDep, supervisor: SupervisorDep, who: OperatorDep, job_id: str
) -> JobPublic:
    """The operator freed the stuck scraper: re-home and resume the interrupted pass."""
    get_job(session, job_id)
    return JobPublic.of(supervisor.reset(job_id, who.who), request.app.state.viewers)


@router.get("/{job_id}/events", responses=NOT_FOUND)
async def read_events(
    session: SessionDep,
    _: ViewerDep,
    job_id: str,
    after: Annotated[int, Query(ge=0, le=2**62, description="Only events with a larger id.")] = 0,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
) -> list[JobEventPublic]:
    """The job's events, oldest first: state changes, safety events, who acted."""
    get_job(session, job_id)
    return [JobEventPublic.of(event) for event in list_events(session, job_id, after=after, limit=limit)]


@router.get("/{job_id}/metrics", responses=NOT_FOUND)
def read_metrics(session: SessionDep, _: ViewerDep, job_id: str) -> dict[str, Any]:
    """Training: evaluations per seed, stages and the mean curve; scraping: per pass; evaluation: per episode."""
    job = get_job(session, job_id)
    return job_metrics(job.kind, Path(job.run_dir), job.params)


@router.get("/{job_id}/files", responses=NOT_FOUND)
def read_files(session: SessionDep, _: ViewerDep, job_id: str) -> list[JobFile]:
    """The files the job wrote (models, recordings, summaries, logs)."""
    job = get_job(session, job_id)
    root = Path(job.run_dir)
    files = []
    if root.is_dir():
        for path in sorted(root.rglob("*")):
            relative = path.relative_to(root).as_posix()
            internal = relative in channel.INTERNAL_FILES or path.name == "STOP"
            if not path.is_file() or path.is_symlink() or internal or path.name.startswith("."):  # .x: half-written
                continue
            stat = path.stat()
            files.append(
                JobFile(
                    path=relative,
                    size=stat.st_size,
                    modified=datetime.fromtimestamp(stat.st_mtime, tz=UTC),
                    url=f"/api/jobs/{job_id}/files/{relative}",
                )
            )
    return files


@router.get("/{job_id}/files/{file_path:path}", response_class=FileResponse, responses=NOT_FOUND)
def download_file(session: SessionDep, _: ViewerDep, job_id: str, file_path: str) -> FileResponse:
    """One of the job's files; nothing outside the job's directory."""
    job = get_job(session, job_id)
    root = Path(job.run_dir).resolve()
    missing = HTTPException(status.HTTP_404_NOT_FOUND, f"job {job_id} has no file {file_path!r}: see its /files")
    try:
        target = (root / file_path).resolve(strict=True)
    except (OSError, RuntimeError, ValueError) as err:
        raise missing from err
    if (
        not target.is_relative_to(root)
        or not target.is_file()
        or target.relative_to(root).as_posix() in (channel.INTERNAL_FILES)
    ):
        raise missing
    return FileResponse(target, filename=target.name)


@router.get(
    "/{job_id}/recording.rrd",
    response_class=FileResponse,
    responses={**NOT_FOUND, 200: {"content": {"application/octet-stream": {}}, "description": "The recording."}},
)
def download_recording(session: SessionDep, _: ViewerDep, job_id: str) -> FileResponse:
    """The job's Rerun recording (open it with `rerun`, or in the viewer); readable while it grows."""
    job = get_job(session, job_id)
    path = Path(job.run_dir) / RECORDING
    if not path.is_file():
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"job {job_id} has no recording yet")
    # The Rerun web viewer, on its own port, fetches it: another origin.
    headers = {"Access-Control-Allow-Origin": "*", "Cache-Control": "no-store"}
    return FileResponse(path, filename=f"{job_id}.rrd", media_type="application/octet-stream", headers=headers)


@router.get(
    "/{job_id}/viser",
    status_code=status.HTTP_307_TEMPORARY_REDIRECT,
    response_class=RedirectResponse,
    responses={**NOT_FOUND, **CONFLICT, **UNAVAILABLE},
)
def open_viser(request: Request, session: SessionDep, principal: ViewerDep, job_id: str) -> RedirectResponse:
    """To the 3D view of a scraping run: live while it runs, a replay (started now) once it has ended.

    A replay is a process of its own: it is started only for a signed-in reader (a token, or the
    dashboard's sign-in; an anonymous one is shown a replay already running, else 401), and at most
    ``SCRAPELAB_MAX_REPLAYS`` run at once (503 beyond, saying so)."""
    job = get_job(session, job_id)
    viewers = request.app.state.viewers
    host = viewers.public_host
    if job.kind != "scrape":
        raise IllegalTransition(f"job {job_id} is a {job.kind} job: the 3D view is for scraping runs")
    if JobState(job.state) in ACTIVE and job.viser_port:
        return RedirectResponse(f"http://{host}:{job.viser_port}/", status_code=status.HTTP_307_TEMPORARY_REDIRECT)
    if JobState(job.state) not in TERMINAL or not (Path(job.run_dir) / channel.MESSAGES).exists():
        raise IllegalTransition(f"job {job_id} is {job.state}: nothing to show yet")
    try:
        port = viewers.replay(job, may_start=principal is not ANONYMOUS)
    except LookupError as err:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "sign in to replay this run: a finished run's 3D replay is a process of the service's own, "
            "started only for a signed-in reader (send an API token as Authorization: Bearer <token>, "
            "or sign in on the dashboard)",
            {"WWW-Authenticate": "Bearer"},
        ) from err
    except RuntimeError as err:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(err)) from err
    return RedirectResponse(f"http://{host}:{port}/", status_code=status.HTTP_307_TEMPORARY_REDIRECT)


async def _stream(
    request: Request, topic: str, first: list[dict[str, Any]], until_ended: bool
) -> AsyncIterator[ServerSentEvent]:
    broadcaster = request.app.state.broadcaster
    subscription = broadcaster.subscribe(topic)
    try:
        for item in first:
            yield ServerSentEvent(event=item["type"], data=item)
            if until_ended and item["type"] == "job" and item["job"]["state"] in TERMINAL:
                return
        while not await request.is_disconnected():
            try:
                item = await asyncio.wait_for(subscription.queue.get(), timeout=10.0)
            except TimeoutError:
                yield ServerSentEvent(comment="keep-alive")
                continue
            yield ServerSentEvent(event=str(item.get("type", "message")), data=item)
            if until_ended and item.get("type") == "job" and item["job"]["state"] in TERMINAL:
                return
    finally:
        broadcaster.unsubscribe(subscription)


def job_snapshot(request: Request, job_id: str) -> dict[str, Any]:
    """The job's record, read before a stream starts (a 404 cannot come once it has)."""
    with request.app.state.sessions() as session:  # not held open for the stream's life
        return json.loads(JobPublic.of(get_job(session, job_id), request.app.state.viewers).model_dump_json())  # type: ignore[no-any-return]


@router.get("/{job_id}/stream", response_class=EventSourceResponse, responses=NOT_FOUND)
async def stream_job(
    request: Request, _: ViewerDep, snapshot: Annotated[dict[str, Any], Depends(job_snapshot)]
) -> AsyncIterator[ServerSentEvent]:
    """Server-sent events of one job, live: job (the record), state, progress, event, metrics,
    telemetry frames. Starts with the job record; ends when the job has ended."""
    job_id = snapshot["id"]
    async for event in _stream(request, job_id, [{"type": "job", "job": snapshot}], until_ended=True):
        yield event


stream_router = APIRouter(tags=["jobs"], responses=AUTH)


@stream_router.get("/stream", response_class=EventSourceResponse)
async def stream_all(request: Request, _: ViewerDep) -> AsyncIterator[ServerSentEvent]:
    """Server-sent events of every job's record as it changes (for live job lists)."""
    async for event in _stream(request, ALL_JOBS, [], until_ended=False):
        yield event
