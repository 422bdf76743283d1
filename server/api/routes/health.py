from __future__ import annotations

from fastapi import APIRouter, Request

from server import __version__
from server.api.deps import SettingsDep, SupervisorDep, ViewerDep
from server.api.responses import AUTH
from server.schemas import Health, Me, NotificationsHealth

router = APIRouter(tags=["service"])


@router.get("/health")
async def health(request: Request, settings: SettingsDep, supervisor: SupervisorDep) -> Health:
    """Is the service up and supervising, at which schema revision, how busy, what is wrong."""
    state = supervisor.health()
    viewer = request.app.state.viewers.status
    problems = list(state.problems)
    # A standby's viewer is down by design while the active service's holds the ports: it starts
    # its own when it takes over (Supervisor.upkeep).
    if viewer["rerun"] == "down" and state.role != "standby":
        problems.append(f"the live Rerun viewer is down: {viewer['reason']}; recordings are still written")
    notifier = request.app.state.notifier
    if notifier.problem is not None:
        problems.append(notifier.problem)
    return Health(
        status="degraded" if problems else "ok",
        version=__version__,
        schema_revision=request.app.state.schema_revision,
        running_jobs=supervisor.running_jobs,
        max_concurrent_jobs=settings.max_concurrent_jobs,
        supervisor=state.role,  # type: ignore[arg-type]
        supervisor_holder=state.holder,
        rerun_viewer=viewer["rerun"],
        replays=len(request.app.state.viewers.replays),
        max_replays=settings.max_replays,
        notifications=NotificationsHealth.model_validate(notifier.status()),
        problems=problems,
    )


@router.get("/me", responses=AUTH)
async def me(who: ViewerDep) -> Me:
    """Who the token (or its absence) signs in as, and whether it may change things."""
    return Me(who=who.who, role=who.role.name, can_write=who.role.name != "viewer")  # type: ignore[arg-type]
