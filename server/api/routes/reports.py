"""A finished run's report, as one self-contained HTML file for the lab notebook (server/report.py)."""

from __future__ import annotations

from datetime import UTC, datetime

from fastapi import APIRouter, HTTPException, Request, status
from fastapi.responses import HTMLResponse

from server.api.deps import SessionDep, SettingsDep, ViewerDep
from server.api.responses import AUTH, NOT_FOUND
from server.api.routes.jobs import get_job
from server.jobs.states import TERMINAL, JobState
from server.jobs.store import list_events
from server.report import render_report
from server.schemas import JobPublic

router = APIRouter(prefix="/jobs", tags=["jobs"], responses=AUTH)

# The report's own policy (set here, so the service's download policy does not replace it): its
# inline styles and nothing else; no script, nothing fetched, never framed.
REPORT_CSP = "default-src 'none'; style-src 'unsafe-inline'; img-src data:; sandbox; frame-ancestors 'none'"
MAX_EVENTS = 10_000


@router.get(
    "/{job_id}/report.html",
    response_class=HTMLResponse,
    responses={**NOT_FOUND, 409: {"description": "The job has not ended yet."}},
)
def download_report(
    request: Request, session: SessionDep, settings: SettingsDep, _: ViewerDep, job_id: str
) -> HTMLResponse:
    """A finished job's report: parameters, outcome, powder, passes, forces and events, in one file."""
    job = get_job(session, job_id)
    if JobState(job.state) not in TERMINAL:
        raise HTTPException(
            status.HTTP_409_CONFLICT, f"job {job_id} is {job.state}: its report is written once it has ended"
        )
    stylesheet_path = settings.web_dir / "report.css"
    stylesheet = stylesheet_path.read_text() if stylesheet_path.is_file() else ""
    document = render_report(
        job,
        list_events(session, job_id, limit=MAX_EVENTS),
        JobPublic.of(job, request.app.state.viewers),
        stylesheet.replace("</", "<\\/"),  # a stylesheet cannot end the <style> element early
        datetime.now(UTC),
    )
    name = f"scrapelab-report-{job_id}.html"
    headers = {
        "Content-Disposition": f'attachment; filename="{name}"',
        "Content-Security-Policy": REPORT_CSP,
        "Cache-Control": "no-store",
    }
    return HTMLResponse(document, headers=headers)
