from __future__ import annotations

import asyncio
import logging
from typing import Any

from fastapi import APIRouter, Request
from sqlalchemy import func, select

from server.api.deps import SessionDep, SettingsDep, ViewerDep
from server.api.responses import AUTH
from server.jobs import leases
from server.jobs.executor import RobotPlacement
from server.jobs.states import JobState
from server.models import Job
from server.robots import RobotProbe
from server.schemas import RobotPublic

logger = logging.getLogger("scrapelab.api")
router = APIRouter(prefix="/robots", tags=["robots"], responses=AUTH)


@router.get("")
async def read_robots(request: Request, session: SessionDep, settings: SettingsDep, _: ViewerDep) -> list[RobotPublic]:
    """The robots a scraping job may name (the simulation first), each idle, busy or unreachable."""
    held = leases.holders(session)
    waiting = dict(
        session.execute(
            select(Job.robot, func.count())
            .where(Job.state == JobState.queued.value, Job.robot.is_not(None))
            .group_by(Job.robot)
        ).all()
    )
    probe: RobotProbe = request.app.state.robot_probe
    robots = list(settings.robot_registry)
    # A busy robot is not probed: its job holds the connection, and the answer is known.
    reasons = await asyncio.gather(*(probe.unreachable(r) if r.name not in held else _none() for r in robots))
    nodes = await _robot_nodes(request)
    return [
        RobotPublic(
            **robot.public(),
            **nodes.get(robot.name, {}),
            state="busy" if robot.name in held else "unreachable" if reason else "idle",
            job_id=held.get(robot.name),
            queued=waiting.get(robot.name, 0),
            reason=reason if robot.name not in held else None,
        )
        for robot, reason in zip(robots, reasons, strict=True)
    ]


async def _none() -> None:
    return None


async def _robot_nodes(request: Request) -> dict[str, dict[str, Any]]:
    """Per robot, the cluster node that holds it (``node``, ``node_connected``); {} off a cluster."""
    executor = getattr(request.app.state, "executor", None)
    if not isinstance(executor, RobotPlacement):
        return {}
    try:
        held = await asyncio.to_thread(executor.robot_nodes)
    except RuntimeError as err:  # the cluster does not answer: the robots are listed without their nodes
        logger.warning("the Ray cluster did not say which nodes hold the robots: %s", err)
        return {}
    return {
        name: {"node": f"{node['node'][:12]}@{node['address']}", "node_connected": node["connected"]}
        for name, node in held.items()
    }
