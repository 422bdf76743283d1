"""The Rerun web viewer, served by the service under a Content-Security-Policy that keeps it on this
machine.

The viewer that ``rerun --serve-web`` serves (server/telemetry.py starts it) sends usage events from
the browser to ``tel.rerun.io`` whatever its ``analytics.json`` says, and its page loads Google's
fonts. Rerun 0.41 gives a page no switch for it: its ``index.html`` hands ``WebHandle`` no analytics
option, no URL parameter reaches one, and its wasm's analytics keep no "enabled" flag in
``localStorage`` (``rerun_config`` holds only an id). So its files pass through here with a policy
whose ``connect-src`` names only this service and the gRPC proxy, and whose ``script-src`` allows
the page's own inline scripts by hash (never a script injected into it): the browser blocks any
other request before it leaves. Job records link here (``LiveViewers.links``), never to Rerun's port.
"""

from __future__ import annotations

import base64
import hashlib
import re
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any

from fastapi import APIRouter, HTTPException, Request, status
from fastapi.responses import Response, StreamingResponse

from server.telemetry import RERUN_VIEWER_PATH, LiveViewers

router = APIRouter(prefix=RERUN_VIEWER_PATH.removeprefix("/api").rstrip("/"), include_in_schema=False)

FILE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")  # the viewer's files lie side by side, no folders
PASSED_HEADERS = ("content-type", "content-length", "rerun-final-length")  # the page's progress bar reads the last
INLINE_SCRIPT = re.compile(rb"<script(?![^>]*\bsrc=)[^>]*>(.*?)</script>", re.DOTALL | re.IGNORECASE)
CHUNK = 1 << 20  # the wasm is 43 MB: a thread-pool hop per MiB
UPSTREAM_TIMEOUT_S = 30.0


def inline_script_hashes(page: bytes) -> list[str]:
    """The CSP hash source of every inline ``<script>`` of ``page``."""
    return [
        "'sha256-" + base64.b64encode(hashlib.sha256(script).digest()).decode() + "'"
        for script in INLINE_SCRIPT.findall(page)
    ]


def viewer_csp(viewers: LiveViewers, script_hashes: list[str]) -> str:
    """What the viewer's page may do: its own files and inline scripts, wasm, and requests to this
    service (recordings) and the gRPC proxy (live runs) only; framed by the dashboard only."""
    service = viewers.service_origins
    return "; ".join(
        [
            "default-src 'none'",
            " ".join(["script-src 'self' 'wasm-unsafe-eval'", *script_hashes]),
            "style-src 'self' 'unsafe-inline'",  # its <style>; a style runs nothing and loads only what img-src allows
            "img-src 'self' data: blob:",
            "font-src 'self' data:",
            "media-src 'self' blob:",
            "worker-src 'self' blob:",
            " ".join(["connect-src 'self'", *service, *viewers.grpc_origins]),
            " ".join(["frame-ancestors 'self'", *service]),
            "base-uri 'none'",
            "form-action 'none'",
            "object-src 'none'",
        ]
    )


@router.get("/")
@router.get("/{name}")
def rerun_viewer_file(request: Request, name: str = "index.html") -> Response:
    """A file of the Rerun web viewer (its page, script, wasm), from the service's Rerun viewer."""
    viewers: LiveViewers = request.app.state.viewers
    if not FILE_NAME.fullmatch(name):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"the Rerun viewer has no file {name!r}")
    if not viewers.rerun_up:
        reason = viewers.status["reason"]
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, f"the Rerun viewer is down: {reason}")
    try:
        upstream = urllib.request.urlopen(f"{viewers.web_viewer_upstream}/{name}", timeout=UPSTREAM_TIMEOUT_S)
    except urllib.error.HTTPError as err:
        err.close()
        raise HTTPException(err.code, f"the Rerun viewer answered {err.code} for {name!r}") from err
    except OSError as err:
        raise HTTPException(status.HTTP_502_BAD_GATEWAY, f"the Rerun viewer did not answer: {err}") from err
    headers = {key: value for key in PASSED_HEADERS if (value := upstream.headers.get(key))}
    headers["Cache-Control"] = "no-cache"  # the files change with the rerun-sdk the service runs
    if name == "index.html":
        with upstream:
            page = upstream.read()
        headers.pop("content-length", None)
        headers["Content-Security-Policy"] = viewer_csp(viewers, inline_script_hashes(page))
        return Response(page, headers=headers)
    headers["Content-Security-Policy"] = viewer_csp(viewers, [])  # a file opened on its own is a page too
    return StreamingResponse(_chunks(upstream), headers=headers)


def _chunks(upstream: Any) -> Iterator[bytes]:
    with upstream:
        while chunk := upstream.read(CHUNK):
            yield chunk
