"""Dependencies of the routes, declared once as ``Annotated`` aliases.

They are ``async`` because they only read request state: a sync dependency costs a trip through
the thread pool on every request. The session they yield is used by the route, in the event loop
for reads (SQLite in WAL mode: a reader never waits for a writer) and in the thread pool for writes.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import Depends, HTTPException, Query, Request, status
from fastapi.security import APIKeyCookie, HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from server.auth import ANONYMOUS, BrowserSessions, Principal, Role, authenticate
from server.jobs.supervisor import Supervisor
from server.settings import Settings

bearer = HTTPBearer(auto_error=False, description="An API token: `Authorization: Bearer <token>`.")
SESSION_COOKIE = "scrapelab_session"
session_cookie = APIKeyCookie(
    name=SESSION_COOKIE,
    auto_error=False,
    description="A browser's sign-in (`POST /api/session`): reads (GET) only, for event streams and links.",
)
# Only reads take the cookie: a browser sends it with any request to /api, a forged one too.
READ_METHODS = frozenset({"GET", "HEAD"})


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


async def get_browser_sessions(request: Request) -> BrowserSessions:
    sessions: BrowserSessions = request.app.state.browser_sessions
    return sessions


BrowserSessionsDep = Annotated[BrowserSessions, Depends(get_browser_sessions)]


async def get_principal(
    request: Request,
    settings: SettingsDep,
    sessions: BrowserSessionsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
    session_id: Annotated[str | None, Depends(session_cookie)],
    token: Annotated[
        str | None,
        Query(deprecated=True, description="The API token, for old scripts (masked in the log): use the header."),
    ] = None,
) -> Principal | None:
    """The header's token, else ``?token=``, else (reads only) the browser's session cookie."""
    secret = credentials.credentials if credentials is not None else token
    if secret:
        principal = authenticate(settings.tokens, secret)
        if principal is None:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                "invalid API token: check the token you sent",
                {"WWW-Authenticate": "Bearer"},
            )
        return principal
    if session_id and request.method in READ_METHODS:
        principal = sessions.principal(session_id)
        if principal is None:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                "this browser's sign-in has expired: sign in again with your API token",
                # Forget it, or every read from this browser would fail the same way.
                {"WWW-Authenticate": "Bearer", "Set-Cookie": expired_session_cookie()},
            )
        return principal
    return ANONYMOUS if settings.public_read else None


def expired_session_cookie() -> str:
    """A ``Set-Cookie`` value that removes the session cookie."""
    return f"{SESSION_COOKIE}=; Max-Age=0; Path=/api; HttpOnly; SameSite=Strict"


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
