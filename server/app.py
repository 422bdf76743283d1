"""The application factory and ``serve``: settings -> database -> supervisor -> routes."""

from __future__ import annotations

import gc
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from server import __version__
from server.api.cache import ResponseCache
from server.api.docs import add_docs
from server.api.errors import BodySizeLimit, request_validation_error
from server.api.main import api_router
from server.api.security import SecurityHeaders, redact_access_log
from server.auth import BrowserSessions
from server.db import make_engine, make_session_factory, migrate
from server.jobs.broadcast import Broadcaster
from server.jobs.executor import Closeable, Executor, LocalProcessExecutor
from server.jobs.lock import describe_self, store_lock
from server.jobs.states import IllegalTransition
from server.jobs.supervisor import JobNotFound, StoreUnavailable, Supervisor
from server.models import Job
from server.notify import Notifier
from server.robots import RobotProbe
from server.schemas import JobPublic
from server.settings import Settings
from server.telemetry import LiveViewers, finalize_recording

logger = logging.getLogger("scrapelab.server")


def create_app(settings: Settings | None = None, executor: Executor | None = None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        settings.jobs_dir.mkdir(parents=True, exist_ok=True)
        engine = make_engine(settings.sqlalchemy_url)
        app.state.schema_revision = migrate(engine)
        app.state.sessions = make_session_factory(engine)
        app.state.response_cache = ResponseCache()
        app.state.response_cache.watch(app.state.sessions)
        notifier = app.state.notifier = Notifier(
            settings.notify_targets if settings.notify_urls.strip() else [],
            settings.dashboard_url,
            timeout_s=settings.notify_timeout_s,
            retries=settings.notify_retries,
            backoff_s=settings.notify_backoff_s,
        )
        notifier.watch(app.state.sessions)  # a run that needs attention or fails: one message, sent off this thread
        notifier.start()
        app.state.broadcaster = Broadcaster()
        viewers = app.state.viewers = LiveViewers(settings)
        viewers.start()

        def snapshot(job: Job) -> dict[str, Any]:
            return JobPublic.of(job, viewers).model_dump(mode="json")

        me = describe_self(settings.port)
        app.state.executor = executor or executor_for(settings)
        app.state.supervisor = Supervisor(
            settings,
            app.state.sessions,
            app.state.executor,
            app.state.broadcaster,
            snapshot,
            viewers.worker_env,
            lock=store_lock(engine, me),
            me=me,
            upkeep=viewers.keep_up,
            check_recording=finalize_recording,
        )
        app.state.supervisor.start()
        # What start-up loaded (pydantic models, the workflows' modules) lives as long as the service:
        # out of the collector's way, its full collections stop costing requests milliseconds.
        gc.collect()
        gc.freeze()
        try:
            yield
        finally:
            app.state.supervisor.stop()
            if isinstance(app.state.executor, Closeable):  # the Ray executor's driver
                app.state.executor.close()
            viewers.stop()
            notifier.stop()
            engine.dispose()

    app = FastAPI(
        title="scrapelab",
        version=__version__,
        summary="Launch, supervise and record training jobs and scraping runs of a vial-scraping robot.",
        lifespan=lifespan,
        docs_url=None,  # add_docs serves /docs and /redoc with their files: FastAPI's load them from a CDN
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.browser_sessions = BrowserSessions(settings.session_ttl_s)
    app.state.robot_probe = RobotProbe()
    # 413 over 1 MiB (no submission can bloat the store); added first, so its 413 gets the headers too.
    app.add_middleware(BodySizeLimit)
    app.add_middleware(SecurityHeaders, viewer_host=LiveViewers(settings).public_host)
    redact_access_log()  # scripts that still send ?token=
    app.include_router(api_router)
    add_docs(app)
    if (settings.web_dir / "index.html").is_file():  # the dashboard, after the API so it shadows none of it
        app.mount("/", StaticFiles(directory=settings.web_dir, html=True), name="dashboard")

    app.add_exception_handler(RequestValidationError, request_validation_error)  # valid JSON, even for NaN

    @app.exception_handler(IllegalTransition)
    async def _conflict(_request: Request, exc: IllegalTransition) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=status.HTTP_409_CONFLICT)

    @app.exception_handler(StoreUnavailable)
    async def _unavailable(_request: Request, exc: StoreUnavailable) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=status.HTTP_503_SERVICE_UNAVAILABLE)

    @app.exception_handler(JobNotFound)
    async def _not_found(_request: Request, exc: JobNotFound) -> JSONResponse:
        return JSONResponse({"detail": f"no job {exc.args[0]!r}"}, status_code=status.HTTP_404_NOT_FOUND)

    return app


def executor_for(settings: Settings) -> Executor:
    """Where the service's workers run: ``SCRAPELAB_EXECUTOR`` (local processes by default; ``inline``:
    threads of this process, server/jobs/inline_executor.py)."""
    if settings.executor == "ray":
        from server.jobs.ray_executor import RayExecutor

        assert settings.ray_address is not None  # the settings refuse ray without it
        token = settings.ray_auth_token.get_secret_value() if settings.ray_auth_token is not None else None
        return RayExecutor(settings.ray_address, settings.ray_namespace, settings.ray_place_timeout_s, token)
    if settings.executor == "inline":
        from server.jobs.inline_executor import InlineExecutor

        return InlineExecutor()
    return LocalProcessExecutor()


def serve(settings: Settings) -> None:
    import uvicorn

    if not settings.configured_tokens:
        logger.info(
            "no API tokens configured: reads are open on loopback, writes need the admin token in %s",
            settings.local_token_file,
        )
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="info")
