"""Security headers on every response, and credentials kept out of the access log.

``SecurityHeaders`` is pure ASGI (no ``BaseHTTPMiddleware``, which would buffer streams and cost
every request a task): per response it only picks one of three prepared header lists by path.

- The dashboard (everything outside ``/api`` and the docs): a Content-Security-Policy that allows
  only its own files, its API and, in frames, its viewers (the Rerun web viewer and the viser
  views, on ports of the public host); nobody may frame it (``frame-ancestors 'none'``, and
  ``X-Frame-Options: DENY`` for old browsers), so no other site can overlay its Abort and Reset.
- Job files (``/api/jobs/{id}/files/...``, ``recording.rrd``): ``default-src 'none'; sandbox``,
  so a file that a job wrote (HTML, SVG) never runs as a page of the service's origin.
- Everything: ``nosniff`` and ``Referrer-Policy: same-origin``.

.. warning:: The dashboard's CSP allows inline ``style`` *attributes* (``style-src-attr``: the
   charts' legend swatches set their colour so), never inline scripts or ``<style>`` elements.
   A page that needs more must load it as a file from ``web/``.
"""

from __future__ import annotations

import logging
import re
from urllib.parse import unquote_plus

from starlette.types import ASGIApp, Message, Receive, Scope, Send

Headers = list[tuple[bytes, bytes]]

COMMON: Headers = [(b"x-content-type-options", b"nosniff"), (b"referrer-policy", b"same-origin")]
NO_FRAMING: Headers = [(b"x-frame-options", b"DENY")]
DOWNLOAD_CSP = "default-src 'none'; sandbox; frame-ancestors 'none'"
# /docs and /redoc are FastAPI's pages (inline script, Swagger UI's files): not framed, else untouched.
DOCS_PATHS = ("/docs", "/redoc")
DOWNLOAD_PATH = re.compile(r"/api/jobs/[^/]+/(files/|recording\.rrd$)")


def dashboard_csp(viewer_host: str) -> str:
    """The dashboard's policy; its viewers are framed from ``http://<viewer_host>:<any port>``."""
    # Viewer ports are per job (viser) or configured (Rerun), so any port of that host. A host
    # source cannot name an IPv6 address: then any http(s) frame, still never a framing of us.
    viewers = "http: https:" if ":" in viewer_host else f"http://{viewer_host}:*"
    return "; ".join(
        [
            "default-src 'self'",
            "script-src 'self'",
            "style-src 'self'",
            "style-src-attr 'unsafe-inline'",
            "img-src 'self' data:",  # the empty favicon (data:,)
            "connect-src 'self'",
            f"frame-src 'self' {viewers}",
            "frame-ancestors 'none'",
            "object-src 'none'",
            "base-uri 'none'",
            "form-action 'self'",
        ]
    )


class SecurityHeaders:
    """Adds the headers above to every HTTP response; a header the route set itself is kept."""

    def __init__(self, app: ASGIApp, viewer_host: str) -> None:
        self.app = app
        self.dashboard: Headers = [
            *COMMON,
            *NO_FRAMING,
            (b"content-security-policy", dashboard_csp(viewer_host).encode()),
        ]
        self.docs: Headers = [*COMMON, *NO_FRAMING, (b"content-security-policy", b"frame-ancestors 'none'")]
        self.download: Headers = [*COMMON, *NO_FRAMING, (b"content-security-policy", DOWNLOAD_CSP.encode())]
        # Not framing headers on the API: /api/jobs/{id}/viser redirects an iframe to the viewer.
        self.api: Headers = COMMON

    def headers_for(self, path: str) -> Headers:
        if path.startswith("/api/"):
            return self.download if DOWNLOAD_PATH.match(path) else self.api
        if path.startswith(DOCS_PATHS):
            return self.docs
        if path == "/openapi.json":
            return self.api
        return self.dashboard

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        extra = self.headers_for(scope["path"])

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", ()))
                present = {name.lower() for name, _ in headers}
                headers.extend(header for header in extra if header[0] not in present)
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)


# Query parameters that carry a credential; also any whose name ends in one of these words.
CREDENTIAL_PARAMS = frozenset({"token", "ticket", "key", "apikey", "secret", "password", "session", "auth", "sig"})
CREDENTIAL_SUFFIXES = ("token", "ticket", "key", "secret", "password", "signature")
_QUERY_PAIR = re.compile(r"([?&])([^=&#\s\"]*)=([^&#\s\"]*)")


def redact_query(text: str) -> str:
    """``/api/stream?token=abc&x=1`` -> ``/api/stream?token=***&x=1`` (names compared decoded)."""
    if "=" not in text:
        return text

    def mask(match: re.Match[str]) -> str:
        name = unquote_plus(match[2]).strip().lower()
        if name in CREDENTIAL_PARAMS or name.endswith(CREDENTIAL_SUFFIXES):
            return f"{match[1]}{match[2]}=***"
        return match[0]

    return _QUERY_PAIR.sub(mask, text)


class RedactCredentials(logging.Filter):
    """Masks credentials in the query strings of uvicorn's access log (its path is one of the args)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(redact_query(arg) if isinstance(arg, str) else arg for arg in record.args)
        if isinstance(record.msg, str):
            record.msg = redact_query(record.msg)
        return True


def redact_access_log(logger_name: str = "uvicorn.access") -> None:
    """Install ``RedactCredentials`` on the access logger, once.

    A filter on the logger, not on a handler: uvicorn's logging configuration (``dictConfig``)
    replaces the logger's handlers, never its filters, so it holds however uvicorn is started.
    """
    logger = logging.getLogger(logger_name)
    if not any(isinstance(existing, RedactCredentials) for existing in logger.filters):
        logger.addFilter(RedactCredentials())
