"""Dependencies of the routes, declared once as ``Annotated`` aliases."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Query, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from server.auth import ANONYMOUS, Principal, Role, authenticate
from server.jobs.supervisor import Supervisor
from server.settings import Settings

bearer = HTTPBearer(auto_error=False, description="An API token: `Authorization: Bearer <token>`.")


def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def get_session(request: Request) -> Iterator[Session]:
    with request.app.state.sessions() as session:
        yield session


def get_supervisor(request: Request) -> Supervisor:
    supervisor: Supervisor = request.app.state.supervisor
    return supervisor


SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
SupervisorDep = Annotated[Supervisor, Depends(get_supervisor)]


def get_principal(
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


def require_viewer(principal: PrincipalDep) -> Principal:
    if principal is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "sign in: send an API token as Authorization: Bearer <token>",
            {"WWW-Authenticate": "Bearer"},
        )
    return principal


def require_operator(principal: PrincipalDep) -> Principal:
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
