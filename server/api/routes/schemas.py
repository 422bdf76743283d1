from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from workflows.messages import message_schemas

router = APIRouter(prefix="/schemas", tags=["service"])
_SCHEMAS = message_schemas()


@router.get("/messages")
async def messages() -> dict[str, Any]:
    """The run-message vocabulary (JSON Schema): message types, event kinds with their severity, commands."""
    return _SCHEMAS
