"""Pages for people: the viewer at ``/`` and offline ``/docs`` and ``/redoc``.

Everything a page loads is served by the app from ``service/static`` (mounted at ``/static``):
the viewer's own files and the vendored Swagger UI, ReDoc and three.js with their licences
(``static/vendor/README.md`` gives versions and provenance). No page reaches a CDN, so they work
on a machine with no internet. The pages need no API key; the calls they make do.
"""

import json
import logging
from functools import cache
from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse, Response
from fastapi.staticfiles import StaticFiles

from service.errors import ServiceError
from service.state import get_state

logger = logging.getLogger("service")

STATIC_DIR = Path(__file__).resolve().parents[1] / "static"
VENDOR = "/static/vendor"
# Replaced in index.html by the settings the page needs before it can call the API.
CONFIG_MARKER = "/*UHMR_CONFIG*/{}"
# ReDoc 2 draws its sidebar logo from this address, always; the served bundle drops it (the
# image's onError then hides it), the vendored file stays byte for byte npm's.
REDOC_LOGO_URL = b'"https://cdn.redoc.ly/redoc/logo-mini.svg"'

router = APIRouter(include_in_schema=False)


def static_files() -> StaticFiles:
    """The app's ``/static`` mount (``service/static``).

    An install without the folder (a wheel built without it as package data) still serves
    the API: the pages then answer 404 and the log says why.
    """
    if not (STATIC_DIR / "index.html").is_file():
        logger.warning("%s is missing from this install: /, /docs and /redoc cannot load their "
                       "scripts (install the package with its service/static files)", STATIC_DIR)
    return StaticFiles(directory=STATIC_DIR, check_dir=False)


def _root(request: Request) -> str:
    root: str = request.scope.get("root_path", "")
    return root.rstrip("/")


def _openapi_url(request: Request) -> str:
    return _root(request) + str(request.app.openapi_url)


@cache
def _index_template() -> str:
    path = STATIC_DIR / "index.html"
    if not path.is_file():
        raise ServiceError(404, "viewer_not_installed",
                           f"the viewer's files are not installed ({path} is missing); the API "
                           "works, see /openapi.json")
    text = path.read_text(encoding="utf-8")
    if CONFIG_MARKER not in text:
        raise RuntimeError(f"service/static/index.html lost its {CONFIG_MARKER!r} marker")
    return text


@router.get("/", response_class=HTMLResponse)
async def viewer(request: Request) -> HTMLResponse:
    """Upload 1..UHMR_MAX_VIEWS views, see the body in 3D and over each photo."""
    s = get_state(request).settings
    # What the page must know before its first call: how many views, whether it needs a key.
    config = {"max_views": s.max_views, "api_key_required": bool(s.api_keys),
              "max_file_bytes": s.max_file_bytes, "refine": s.refine}
    # "</" cannot occur in this JSON (numbers, booleans and a RefineMode), so it cannot close
    # the script.
    html = _index_template().replace(CONFIG_MARKER, json.dumps(config))
    return HTMLResponse(html, headers={"Cache-Control": "no-cache"})


@router.get("/docs", response_class=HTMLResponse)
async def swagger_ui(request: Request) -> HTMLResponse:
    """Swagger UI from the vendored ``swagger-ui-dist``."""
    root = _root(request)
    return get_swagger_ui_html(
        openapi_url=_openapi_url(request),
        title=f"{request.app.title} - Swagger UI",
        swagger_js_url=f"{root}{VENDOR}/swagger-ui/swagger-ui-bundle.js",
        swagger_css_url=f"{root}{VENDOR}/swagger-ui/swagger-ui.css",
        swagger_favicon_url=f"{root}{VENDOR}/swagger-ui/favicon-32x32.png",
        # No call to swagger.io's online validator.
        swagger_ui_parameters={"validatorUrl": None},
    )


@router.get("/redoc", response_class=HTMLResponse)
async def redoc(request: Request) -> HTMLResponse:
    """ReDoc from the vendored ``redoc`` standalone bundle, without Google Fonts."""
    root = _root(request)
    return get_redoc_html(
        openapi_url=_openapi_url(request),
        title=f"{request.app.title} - ReDoc",
        redoc_js_url=f"{root}/redoc/redoc.standalone.js",
        redoc_favicon_url=f"{root}{VENDOR}/swagger-ui/favicon-32x32.png",
        with_google_fonts=False,
    )


@cache
def _redoc_bundle() -> bytes:
    data = (STATIC_DIR / "vendor" / "redoc" / "redoc.standalone.js").read_bytes()
    if REDOC_LOGO_URL not in data:
        raise RuntimeError("the vendored ReDoc no longer has its CDN logo: update pages.py")
    return data.replace(REDOC_LOGO_URL, b'""')


@router.get("/redoc/redoc.standalone.js")
async def redoc_bundle() -> Response:
    """The vendored ReDoc bundle without its one CDN address (the sidebar logo)."""
    return Response(_redoc_bundle(), media_type="text/javascript",
                    headers={"Cache-Control": "public, max-age=3600"})
