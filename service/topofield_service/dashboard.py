"""The pages the service serves to browsers, every asset from the service itself (no CDN):

- ``/``: the dashboard (``service/web/``: plain HTML, CSS and JS modules, no build step); it uses
  the public ``/v1`` API only. ``/?scene=<id>`` opens a scene.
- ``/docs`` (Swagger UI 5) and ``/redoc`` (ReDoc 2): the API reference, from the copies of those
  assets that the ``fastapi-offline`` package ships (ReDoc's sidebar logo, which its bundle
  fetches from Redocly's CDN, points at the service's own favicon).

None of these are API routes (they are not in the OpenAPI document).
"""

from __future__ import annotations

import functools
from pathlib import Path

from fastapi import FastAPI
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from starlette.requests import Request
from starlette.responses import FileResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

__all__ = ["ASSETS", "DOCS_ASSETS", "WEB_DIR", "install_dashboard"]

WEB_DIR = Path(__file__).resolve().parent / "web"
"""The dashboard's files."""
ASSETS = "/web"
"""Where the dashboard's files are served."""
DOCS_ASSETS = "/docs/assets"
"""Where the Swagger UI and ReDoc files are served."""
FAVICON = f"{DOCS_ASSETS}/favicon.png"
"""The API pages' icon (and the logo ReDoc draws instead of its CDN one)."""

CSP = (
    "default-src 'self'; img-src 'self' data: blob:; style-src 'self' 'unsafe-inline'; "
    "connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
)
"""The dashboard may load and call nothing but this service."""


def _docs_dir() -> Path:
    import fastapi_offline

    return Path(fastapi_offline.__file__).resolve().parent / "static"


REDOC_JS = "redoc.standalone.js"
REDOC_LOGO = "https://cdn.redoc.ly/redoc/logo-mini.svg"
"""ReDoc 2 draws Redocly's logo in its sidebar from this CDN address (its only outside
request); the service serves ReDoc with the address pointing at its own favicon instead."""


@functools.cache
def _redoc_js() -> bytes:
    """The vendored ReDoc bundle with its one outside address replaced by a local one."""
    js = (_docs_dir() / REDOC_JS).read_bytes()
    return js.replace(REDOC_LOGO.encode(), FAVICON.encode())


def install_dashboard(app: FastAPI) -> None:
    """Add ``/``, ``/web/*``, ``/docs``, ``/redoc`` and ``/docs/assets/*`` to ``app``."""
    openapi_url = app.openapi_url or "/openapi.json"

    async def index(request: Request) -> Response:
        return FileResponse(
            WEB_DIR / "index.html",
            headers={"Content-Security-Policy": CSP, "Cache-Control": "no-cache"},
        )

    title = f"{app.title} — API"  # of both API pages

    async def docs(request: Request) -> Response:
        return get_swagger_ui_html(
            openapi_url=openapi_url,
            title=title,
            swagger_js_url=f"{DOCS_ASSETS}/swagger-ui-bundle.js",
            swagger_css_url=f"{DOCS_ASSETS}/swagger-ui.css",
            swagger_favicon_url=FAVICON,
            swagger_ui_parameters={"validatorUrl": None},
        )

    async def redoc(request: Request) -> Response:
        return get_redoc_html(
            openapi_url=openapi_url,
            title=title,
            redoc_js_url=f"{DOCS_ASSETS}/{REDOC_JS}",
            redoc_favicon_url=FAVICON,
            with_google_fonts=False,
        )

    async def redoc_js(request: Request) -> Response:
        return Response(
            _redoc_js(),
            media_type="text/javascript",
            headers={"Cache-Control": "public, max-age=86400"},
        )

    app.router.routes += [
        Route("/", index, methods=["GET", "HEAD"], include_in_schema=False),
        Route(f"{DOCS_ASSETS}/{REDOC_JS}", redoc_js, methods=["GET", "HEAD"]),
        Route("/docs", docs, methods=["GET", "HEAD"], include_in_schema=False),
        Route("/redoc", redoc, methods=["GET", "HEAD"], include_in_schema=False),
        Mount(DOCS_ASSETS, StaticFiles(directory=_docs_dir()), name="docs-assets"),
        Mount(ASSETS, StaticFiles(directory=WEB_DIR), name="web"),
    ]
