"""The error responses routes document (every error body is ``{"detail": ...}``)."""

from __future__ import annotations

from typing import Any

from server.schemas import Problem

Responses = dict[int | str, dict[str, Any]]

AUTH: Responses = {
    401: {"model": Problem, "description": "No token where one is needed, or an invalid one."},
    403: {"model": Problem, "description": "The token's role may not do this."},
}
NOT_FOUND: Responses = {404: {"model": Problem, "description": "No such job (or file)."}}
CONFLICT: Responses = {409: {"model": Problem, "description": "The job's state does not allow this."}}
UNAVAILABLE: Responses = {
    503: {"model": Problem, "description": "The job store refused the change (nothing was changed): try again."}
}
