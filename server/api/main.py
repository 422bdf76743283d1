from fastapi import APIRouter

from server.api.routes import health, jobs, policies, reports, robots, schemas, session, training, viewer

api_router = APIRouter(prefix="/api")
api_router.include_router(health.router)
api_router.include_router(schemas.router)
api_router.include_router(session.router)
api_router.include_router(jobs.router)
api_router.include_router(jobs.stream_router)
api_router.include_router(reports.router)
api_router.include_router(policies.router)
api_router.include_router(robots.router)
api_router.include_router(training.router)
api_router.include_router(viewer.router)
