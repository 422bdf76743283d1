"""Dependencies of the routes, declared once as ``Annotated`` aliases.

They are ``async`` because they only read request state: a sync dependency costs a trip through
the thread pool on every request. The session they yield is used by the route, in the event loop
for reads (SQLite in WAL mode: a reader never waits for a writer) and in the thread pool for writes.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import Depends, HTTPException, Query, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from server.auth import ANONYMOUS, Principal, Role, authenticate
from server.jobs.supervisor import Supervisor
from server.settings import Settings

bearer = HTTPBearer(auto_error=False, description="An API token: `Authorization: Bearer <token>`.")


async def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


async def get_session(request: Request) -> AsyncIterator[Session]:
    with request.app.state.sessions() as session:
        yield session


async def get_supervisor(request: Request) -> Supervisor:
    supervisor: Supervisor = request.app.state.supervisor
    return supervisor


SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
SupervisorDep = Annotated[Supervisor, Depends(get_supervisor)]


async def get_principal(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
    token: Annotated[str | None, Query(description="The API token, for clients that cannot set headers.")] = None,
) -> Principal | None:
    secret = credentials.credentials if credentials is not None else token
    if not secret:
        return ANONYMOUS if settings.public_read else None
    principal = authenticate(settings.tokens, secret)
    if principal is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, "invalid API token: check the token you sent", {"WWW-Authenticate": "Bearer"}
        )
    return principal


PrincipalDep = Annotated[Principal | None, Depends(get_principal)]


async def require_viewer(principal: PrincipalDep) -> Principal:
    if principal is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "sign in: send an API token as Authorization: Bearer <token>",
            {"WWW-Authenticate": "Bearer"},
        )
    return principal


async def require_operator(principal: PrincipalDep) -> Principal:
    if principal is None or principal is ANONYMOUS:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "this changes things: send an operator token as Authorization: Bearer <token>",
            {"WWW-Authenticate": "Bearer"},
        )
    if principal.role < Role.operator:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN, f"{principal.who} is a {principal.role.name}: this needs an operator token"
        )
    return principal


ViewerDep = Annotated[Principal, Depends(require_viewer)]
OperatorDep = Annotated[Principal, Depends(require_operator)]
