"""The browser's routes: the landing page ``/``, the viewer ``/viewer``, the API docs
``/docs`` and ``/redoc`` (Swagger UI and ReDoc served from the package, not a CDN), the
static assets under ``/static/``, and the built-in examples ``/v1/examples``.

Every asset is package data of :mod:`rodforce.app.viewer`: the pages work on a network
without internet access. URLs in the generated pages carry the ASGI ``root_path``, so
the service may sit behind a proxy under a path prefix.
"""

from __future__ import annotations

import html
from functools import lru_cache

from fastapi import APIRouter, FastAPI, Request, Security
from fastapi.openapi.docs import (
    get_redoc_html,
    get_swagger_ui_html,
    get_swagger_ui_oauth2_redirect_html,
)
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Field

from rodforce.app.errors import ApiError
from rodforce.app.routes import ERRORS, api_key_doc
from rodforce.app.schemas import ErrorResponse
from rodforce.app.viewer import EXAMPLES, HOME_PAGE, STATIC_DIR, VIEWER_PAGE, example

DOCS_URL, REDOC_URL, OAUTH2_REDIRECT_URL = "/docs", "/redoc", "/docs/oauth2-redirect"
STATIC_URL = "/static"
SWAGGER_JS = "/static/vendor/swagger-ui/swagger-ui-bundle.js"
SWAGGER_CSS = "/static/vendor/swagger-ui/swagger-ui.css"
FAVICON_PNG = "/static/vendor/swagger-ui/favicon-32x32.png"
REDOC_JS = "/static/vendor/redoc/redoc.standalone.js"
# Montserrat and Roboto, which FastAPI's ReDoc page takes from fonts.googleapis.com.
FONTS_CSS = "/static/vendor/fonts/fonts.css"

pages = APIRouter(include_in_schema=False)
examples = APIRouter(prefix="/v1", dependencies=[Security(api_key_doc)], responses=ERRORS,
                     tags=["examples"])


def _root(request: Request) -> str:
    return request.scope.get("root_path", "").rstrip("/")


# -- content negotiation --------------------------------------------------------------------
def _quality(accept: str, media: str) -> float:
    """The q of ``media`` in an ``Accept`` header when it is named explicitly (0 if not)."""
    best = 0.0
    for part in accept.split(","):
        kind, *params = (p.strip() for p in part.split(";"))
        if kind.lower() != media:
            continue
        q = 1.0
        for p in params:
            name, _, value = p.partition("=")
            if name.strip().lower() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 0.0
        best = max(best, q)
    return best


def wants_html(accept: str | None) -> bool:
    """Whether a client asks for HTML rather than JSON: it names ``text/html`` (as browsers
    do) at least as high as ``application/json``. ``*/*`` or no header (curl, scripts)
    keeps the JSON answer ``/`` has always given."""
    if not accept:
        return False
    html = max(_quality(accept, "text/html"), _quality(accept, "application/xhtml+xml"))
    return html > 0 and html >= _quality(accept, "application/json")


INDEX_JSON = {"service": "rodforce", "viewer": "/viewer", "docs": DOCS_URL, "redoc": REDOC_URL,
              "openapi": "/openapi.json", "examples": "/v1/examples", "example": "/v1/example",
              "estimate": "/v1/estimate", "health": "/healthz", "ready": "/readyz",
              "metrics": "/metrics"}


@lru_cache(maxsize=1)
def home_page() -> str:
    """The landing page, with a link to the viewer for each built-in example."""
    items = "\n".join(
        f'      <li><a href="viewer?example={e.name}">{html.escape(e.title)}</a>: '
        f"{html.escape(e.description)}</li>" for e in EXAMPLES)
    return HOME_PAGE.read_text().replace("<!-- EXAMPLES -->", items)


@pages.get("/")
async def index(request: Request) -> Response:
    """The landing page for a browser (links to the viewer, docs, health and metrics);
    the JSON index of the service's URLs for anyone else."""
    headers = {"Vary": "Accept"}
    if wants_html(request.headers.get("accept")):
        return HTMLResponse(home_page(), headers=headers)
    return JSONResponse(INDEX_JSON, headers=headers)


@pages.get("/viewer")
async def viewer() -> FileResponse:
    """The viewer: open a frame, a sequence or a 3D Slicer curve and see the forces."""
    return FileResponse(VIEWER_PAGE, media_type="text/html; charset=utf-8")


@pages.get("/favicon.ico")
async def favicon() -> FileResponse:
    return FileResponse(STATIC_DIR / "favicon.png", media_type="image/png")


# -- offline API docs -----------------------------------------------------------------------
@pages.get(DOCS_URL)
async def swagger_ui(request: Request) -> HTMLResponse:
    """FastAPI's Swagger UI page, its script and style sheet from the package."""
    app: FastAPI = request.app
    root = _root(request)
    return get_swagger_ui_html(
        openapi_url=root + (app.openapi_url or "/openapi.json"),
        title=f"{app.title} - Swagger UI",
        oauth2_redirect_url=root + OAUTH2_REDIRECT_URL,
        swagger_js_url=root + SWAGGER_JS,
        swagger_css_url=root + SWAGGER_CSS,
        swagger_favicon_url=root + FAVICON_PNG,
        init_oauth=app.swagger_ui_init_oauth,
        # No "valid spec" badge fetched from validator.swagger.io.
        swagger_ui_parameters={"validatorUrl": None, **(app.swagger_ui_parameters or {})},
    )


@pages.get(OAUTH2_REDIRECT_URL)
async def swagger_ui_redirect() -> HTMLResponse:
    return get_swagger_ui_oauth2_redirect_html()


@pages.get(REDOC_URL)
async def redoc(request: Request) -> HTMLResponse:
    """FastAPI's ReDoc page, its script and fonts from the package (no Google Fonts)."""
    app: FastAPI = request.app
    root = _root(request)
    page = get_redoc_html(
        openapi_url=root + (app.openapi_url or "/openapi.json"),
        title=f"{app.title} - ReDoc",
        redoc_js_url=root + REDOC_JS,
        redoc_favicon_url=root + FAVICON_PNG,
        with_google_fonts=False,
    )
    # The same fonts as FastAPI's default page, from the package.
    html = bytes(page.body).decode().replace(
        "<style>", f'<link href="{root}{FONTS_CSS}" rel="stylesheet">\n    <style>', 1)
    return HTMLResponse(html)


def mount_static(app: FastAPI) -> None:
    """Serve ``app/viewer/static`` at ``/static`` (the viewer's and the docs' assets)."""
    app.mount(STATIC_URL, StaticFiles(directory=STATIC_DIR), name="static")


# -- built-in examples ----------------------------------------------------------------------
class ExampleInfo(BaseModel):
    name: str = Field(..., description="Use it in /v1/examples/{name} and /viewer?example=")
    kind: str = Field(..., description="'frame' (POST it to /v1/estimate) or 'sequence' "
                      "(POST it to /v1/estimate/sequence)")
    title: str
    description: str
    request: str = Field(..., description="URL of the request body")
    post_to: str = Field(..., description="The route that solves it")
    viewer: str = Field(..., description="URL of the viewer showing it")


class ExampleList(BaseModel):
    examples: list[ExampleInfo]


@examples.get("/examples", response_model=ExampleList,
              summary="The built-in example requests (frames, a 3D Slicer curve, a sequence)")
async def list_examples() -> dict:
    """Their names, what they show and where to send them. The first is also served by
    ``GET /v1/example``."""
    return {"examples": [
        {"name": e.name, "kind": e.kind, "title": e.title, "description": e.description,
         "request": f"/v1/examples/{e.name}", "post_to": e.endpoint,
         "viewer": f"/viewer?example={e.name}"}
        for e in EXAMPLES
    ]}


_REQUEST_SCHEMA = {"anyOf": [{"$ref": "#/components/schemas/EstimateRequest"},
                             {"$ref": "#/components/schemas/SequenceRequest"}]}


@examples.get("/examples/{name}", summary="One built-in example request",
              response_class=JSONResponse,
              responses={200: {"description": "The request: a frame (EstimateRequest) or a "
                               "sequence (SequenceRequest); see kind in /v1/examples",
                               "content": {"application/json": {"schema": _REQUEST_SCHEMA}}},
                         404: {"model": ErrorResponse, "description": "No example of that name"}})
async def get_example(name: str) -> JSONResponse:
    """The request body of example ``name``, ready to POST to its ``post_to`` route."""
    found = example(name)
    if found is None:
        names = ", ".join(e.name for e in EXAMPLES)
        shown = name if len(name) <= 60 else name[:57] + "..."
        raise ApiError(404, "not_found",
                       f"examples/{shown}: no built-in example of that name (there are: {names})",
                       [{"field": "name", "message": f"not one of {names}", "type": "not_found"}])
    return JSONResponse(found.load())
