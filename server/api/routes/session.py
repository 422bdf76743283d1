"""A browser's sign-in: the token, sent once in a header, buys a read-only session cookie.

``EventSource`` cannot send headers, and a token in the URL ends up in access logs, browser history
and ``Referer`` headers. A cookie rather than a single-use stream ticket: ``EventSource`` reconnects
by itself with the same URL, which a used ticket would refuse, while the browser sends the cookie
again with every reconnection. The cookie holds a random session id (``BrowserSessions``), never the
token; it is HttpOnly (no script reads it), SameSite=Strict, on ``/api`` only, and accepted on GET
requests alone, so it cannot be used to change anything, by the dashboard or by a forged request.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from fastapi.security import HTTPAuthorizationCredentials

from server.api.deps import (
    SESSION_COOKIE,
    BrowserSessionsDep,
    SettingsDep,
    bearer,
    expired_session_cookie,
    session_cookie,
)
from server.api.responses import AUTH
from server.auth import authenticate
from server.schemas import Me

router = APIRouter(prefix="/session", tags=["service"])


@router.post("", responses=AUTH)
async def sign_in(
    request: Request,
    response: Response,
    settings: SettingsDep,
    sessions: BrowserSessionsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
    old_session: Annotated[str | None, Depends(session_cookie)],
) -> Me:
    """Sign this browser in for reading (event streams, links): a session cookie, never the token."""
    principal = authenticate(settings.tokens, credentials.credentials) if credentials is not None else None
    if principal is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "send a valid API token as Authorization: Bearer <token> to sign in",
            {"WWW-Authenticate": "Bearer"},
        )
    if old_session:
        sessions.close(old_session)  # a browser holds one session: signing in again replaces it
    response.set_cookie(
        SESSION_COOKIE,
        sessions.open(principal),
        path="/api",
        httponly=True,
        samesite="strict",
        secure=request.url.scheme == "https",
        # No max_age: the browser forgets it when it closes; the service after session_ttl_s.
    )
    response.headers["Cache-Control"] = "no-store"
    return Me(who=principal.who, role=principal.role.name, can_write=principal.role.name != "viewer")  # type: ignore[arg-type]


@router.delete("", status_code=status.HTTP_204_NO_CONTENT)
async def sign_out(sessions: BrowserSessionsDep, session: Annotated[str | None, Depends(session_cookie)]) -> Response:
    """Sign this browser out: its session ends and its cookie is removed."""
    if session:
        sessions.close(session)
    return Response(status_code=status.HTTP_204_NO_CONTENT, headers={"Set-Cookie": expired_session_cookie()})
