"""The API docs, Swagger UI at ``/docs`` and ReDoc at ``/redoc``, with every file they load served by
the service itself: FastAPI's own pages load them from cdn.jsdelivr.net and fastapi.tiangolo.com.

The files are those that ``fastapi-standalone-docs`` ships (Swagger UI, ReDoc with its Redocly logo
made local, FastAPI's favicon), mounted at ``/docs-assets``. That package's own ``StandaloneDocs``
is not used: it replaces FastAPI's page functions for every app in the process.

.. warning:: ``ASSETS`` is that package's folder layout, not a documented API: after an upgrade,
   ``tests/server/test_docs.py`` tells whether every file is still there.
"""

from __future__ import annotations

from pathlib import Path

import fastapi_standalone_docs
from fastapi import FastAPI, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles

ASSETS = Path(fastapi_standalone_docs.__file__).parent / "static"
ASSETS_URL = "/docs-assets"  # under /docs, so SecurityHeaders gives the files the docs' headers
SWAGGER_URL = "/docs"
OAUTH2_REDIRECT_URL = "/docs/oauth2-redirect"
REDOC_URL = "/redoc"


def add_docs(app: FastAPI) -> None:
    """The two pages, Swagger UI's OAuth2 redirect and the files; before any mount at ``/``."""
    openapi_url = app.openapi_url
    if openapi_url is None:
        return

    def prefix(request: Request) -> str:
        """Behind a proxy that strips a prefix, every URL of the page carries it (as FastAPI's do)."""
        return str(request.scope.get("root_path", "")).rstrip("/")

    async def swagger_ui(request: Request) -> HTMLResponse:
        root = prefix(request)
        return get_swagger_ui_html(
            openapi_url=f"{root}{openapi_url}",
            title=f"{app.title} - Swagger UI",
            swagger_js_url=f"{root}{ASSETS_URL}/swagger/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{ASSETS_URL}/swagger/swagger-ui.css",
            swagger_favicon_url=f"{root}{ASSETS_URL}/fastapi/favicon.png",
            oauth2_redirect_url=f"{root}{OAUTH2_REDIRECT_URL}",
            # Never the badge that sends the schema's URL to validator.swagger.io, whatever the layout.
            swagger_ui_parameters={"validatorUrl": None, **(app.swagger_ui_parameters or {})},
        )

    async def oauth2_redirect(_request: Request) -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    async def redoc(request: Request) -> HTMLResponse:
        root = prefix(request)
        return get_redoc_html(
            openapi_url=f"{root}{openapi_url}",
            title=f"{app.title} - ReDoc",
            redoc_js_url=f"{root}{ASSETS_URL}/redoc/redoc.standalone.js",
            redoc_favicon_url=f"{root}{ASSETS_URL}/fastapi/favicon.png",
            with_google_fonts=False,  # the fonts would come from fonts.googleapis.com
        )

    async def redoc_logo(_request: Request) -> FileResponse:
        # The package's ReDoc asks for its logo next to the page (``location.pathname + "/logo-mini.svg"``).
        return FileResponse(ASSETS / "redoc" / "logo-mini.svg", media_type="image/svg+xml")

    app.add_route(SWAGGER_URL, swagger_ui, include_in_schema=False)
    app.add_route(OAUTH2_REDIRECT_URL, oauth2_redirect, include_in_schema=False)
    app.add_route(REDOC_URL, redoc, include_in_schema=False)
    app.add_route(f"{REDOC_URL}/logo-mini.svg", redoc_logo, include_in_schema=False)
    app.mount(ASSETS_URL, StaticFiles(directory=ASSETS), name="docs-assets")
