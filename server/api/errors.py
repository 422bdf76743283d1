"""Error responses that are always valid JSON and say what to do next.

- 422: the validation errors, with what JSON cannot hold (NaN, Infinity) rendered as strings, what
  UTF-8 cannot hold (a lone UTF-16 surrogate, which a JSON body may carry as ``"\\ud800"``) written
  as its escape, and long inputs left out, so that a bad request is never answered by a 500 or
  echoed back in full;
- 413: a request body over ``MAX_BODY_BYTES``, refused before it is parsed;
- 507 / 503: the data directory or the database cannot take a job (disk full, or another I/O error).
"""

from __future__ import annotations

import errno
import json
import math
import sqlite3
from typing import Any

from fastapi import HTTPException, Request, status
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DBAPIError
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server.api.responses import Responses
from server.schemas import Problem

MAX_BODY_BYTES = 1 << 20  # a job's parameters are a few kilobytes; the largest legitimate one is far below
MAX_ERRORS = 50  # a 422 lists at most this many errors (a list of bad items would make one each)
MAX_INPUT_CHARS = 200  # an error shows the input it refused only when it is this short as JSON

SUBMIT_ERRORS: Responses = {
    413: {"model": Problem, "description": f"The request body is over {MAX_BODY_BYTES} bytes."},
    503: {"model": Problem, "description": "The data directory or the database could not record the job."},
    507: {"model": Problem, "description": "The disk of the data directory (or the database) is full."},
}


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float as a string (``"NaN"``, ``"Infinity"``, ``"-Infinity"``)."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, dict):
        return {str(key): json_safe(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(item) for item in value]
    return value


def text_safe(value: Any) -> Any:
    """``value`` with every lone UTF-16 surrogate in its text (keys too) written as its escape, the
    six characters ``\\ud800``: text that UTF-8, and so a response, can hold."""
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            return value.encode("utf-8", "backslashreplace").decode("utf-8")
        return value
    if isinstance(value, dict):
        return {text_safe(key): text_safe(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [text_safe(item) for item in value]
    return value


class ErrorResponse(JSONResponse):
    """JSON that any content renders to: a lone surrogate still left is sent as its JSON escape."""

    def render(self, content: Any) -> bytes:
        text = json.dumps(content, ensure_ascii=False, allow_nan=False, indent=None, separators=(",", ":"))
        return text.encode("utf-8", "backslashreplace")  # inside a JSON string, \udXXX is that escape


def _is_non_finite(value: Any) -> bool:
    return isinstance(value, float) and not math.isfinite(value)


def validation_problems(errors: Any) -> list[dict[str, Any]]:
    """FastAPI's validation errors as a JSON-safe list: ``loc``, ``msg``, ``type``, ``ctx`` and a short
    ``input``, each encodable as UTF-8 whatever the request held."""
    errors = list(errors)
    problems = []
    for error in errors[:MAX_ERRORS]:
        raw_input = error.get("input")
        problem: dict[str, Any] = {
            "loc": [part if isinstance(part, int) else str(part) for part in error.get("loc", ())],
            "msg": str(error.get("msg", "")),
            "type": str(error.get("type", "value_error")),
        }
        if problem["type"] == "string_unicode":  # pydantic's "unable to parse raw data" does not say what is wrong
            problem["msg"] = (
                "Input should be valid Unicode text: it holds a lone UTF-16 surrogate (such as \\ud800 without "
                "its pair), which is not a character; send the text as UTF-8, a character beyond U+FFFF as its "
                "surrogate pair"
            )
        elif _is_non_finite(raw_input) and problem["type"] != "finite_number":
            # A bound (ge, le) also refuses NaN and Infinity, but "should be >= 0.006" does not say why.
            problem["msg"], problem["type"] = "Input should be a finite number", "finite_number"
        elif isinstance(error.get("ctx"), dict):  # the bound that was broken; a validator's error as its text
            ctx = {key: str(value) if isinstance(value, Exception) else value for key, value in error["ctx"].items()}
            problem["ctx"] = json_safe(jsonable_encoder(ctx))
        if "input" in error:
            shown = json_safe(jsonable_encoder(raw_input))
            if len(json.dumps(shown)) <= MAX_INPUT_CHARS:
                problem["input"] = shown
        problems.append(text_safe(problem))
    if len(errors) > MAX_ERRORS:
        problems.append(
            {
                "loc": ["body"],
                "msg": f"and {len(errors) - MAX_ERRORS} more errors: fix these first",
                "type": "too_many_errors",
            }
        )
    return problems


async def request_validation_error(_request: Request, exc: Exception) -> JSONResponse:
    """422 with the errors; its body is valid JSON whatever the request held."""
    if not isinstance(exc, RequestValidationError):  # registered for it alone
        raise exc
    return ErrorResponse(
        {"detail": validation_problems(exc.errors())}, status_code=status.HTTP_422_UNPROCESSABLE_CONTENT
    )


class BodySizeLimit:
    """Refuses a request whose body is over ``max_bytes`` with a 413, before anything parses it.

    The body is read here (up to the limit) and handed on whole: a declared ``Content-Length`` over
    the limit is refused without reading, a chunked body as soon as it goes over.
    """

    def __init__(self, app: ASGIApp, max_bytes: int = MAX_BODY_BYTES) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope["headers"]).get(b"content-length", b"")
        if declared.isdigit() and int(declared) > self.max_bytes:
            await self._refuse(scope, receive, send)
            return
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away: pass that on
                first: Message = message
                break
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            if size > self.max_bytes:
                await self._refuse(scope, receive, send)
                return
            if not message.get("more_body", False):
                first = {"type": "http.request", "body": b"".join(chunks), "more_body": False}
                break
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return first
            return await receive()

        await self.app(scope, replay, send)

    async def _refuse(self, scope: Scope, receive: Receive, send: Send) -> None:
        response = JSONResponse(
            {
                "detail": f"the request body is over {self.max_bytes} bytes ({self.max_bytes // 1024} KiB), "
                "the most this service accepts: a job's parameters need a few kilobytes; send fewer or shorter values"
            },
            status_code=status.HTTP_413_CONTENT_TOO_LARGE,
            headers={"Connection": "close"},
        )
        await response(scope, receive, send)


def storage_error(err: BaseException, data_dir: str) -> HTTPException:
    """507 when the disk under the data directory (or the database) is full, 503 for other I/O errors."""
    if _disk_full(err):
        return HTTPException(
            status.HTTP_507_INSUFFICIENT_STORAGE,
            f"the disk of the data directory ({data_dir}) or of the database is full: the job was not submitted. "
            "Free space there (old jobs' directories under jobs/, or other files), then submit it again",
        )
    reason = err.strerror if isinstance(err, OSError) and err.strerror else type(err).__name__
    return HTTPException(
        status.HTTP_503_SERVICE_UNAVAILABLE,
        f"the job could not be recorded ({reason}): the job was not submitted. Check that the data directory "
        f"({data_dir}) and the database are reachable and writable, then submit it again",
    )


def _disk_full(err: BaseException) -> bool:
    if isinstance(err, OSError):
        return err.errno in (errno.ENOSPC, errno.EDQUOT)
    if isinstance(err, DBAPIError):
        driver = err.orig
        # SQLite: SQLITE_FULL ("database or disk is full"); PostgreSQL: SQLSTATE 53100 (disk_full).
        return (
            getattr(driver, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL
            or getattr(driver, "sqlstate", None) == "53100"
            or "disk is full" in str(driver)
        )
    return False
