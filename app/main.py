"""The FastAPI application: :func:`create_app`.

Run it with ``rodforce serve`` (see :mod:`app.server`), or under any ASGI server as
``uvicorn --factory app.main:create_app``. Both read the settings from the environment, so
both solve in ``RODFORCE_WORKERS`` worker processes (:mod:`app.worker`), started and warmed
by the lifespan below and stopped with it; uvicorn's own ``--workers`` would give each of
its processes a set of them (``RODFORCE_WORKER_KIND=threads``: none).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    # One BLAS thread per solve: the worker pool provides the parallelism, and threaded
    # BLAS on these small dense kernels is slower and oversubscribes the cores.
    os.environ.setdefault(_var, "1")

import threading  # noqa: E402
from contextlib import asynccontextmanager  # noqa: E402

from fastapi import FastAPI, Request  # noqa: E402
from fastapi.exceptions import RequestValidationError  # noqa: E402
from fastapi.responses import JSONResponse  # noqa: E402
from starlette.exceptions import HTTPException as StarletteHTTPException  # noqa: E402

from rodforce import __version__ as VERSION  # noqa: E402  (the installed package's)
from rodforce.app import errors, worker  # noqa: E402  (worker: svc.worker)
from rodforce.app.calibrate import calibrate_api, calibrate_pages  # noqa: E402
from rodforce.app.errors import ApiError  # noqa: E402
from rodforce.app.jsonlog import get_logger  # noqa: E402
from rodforce.app.middleware import ServiceMiddleware  # noqa: E402
from rodforce.app.pages import examples, mount_static, pages  # noqa: E402
from rodforce.app.routes import ESTIMATE_BODY, ops, v1  # noqa: E402
from rodforce.app.service import Service  # noqa: E402
from rodforce.app.settings import Settings  # noqa: E402
from rodforce.app.stream import stream  # noqa: E402

DESCRIPTION = """\
Contact forces on a guidewire or catheter from its imaged centerline (linearized
Cosserat rod). Units: mm, mN, N·mm². Arclength `s` is measured from the distal tip.
`force_mN` is the force the surroundings exert on the instrument, in the frame of the
input points (LPS mm for 3D Slicer markups input).

Errors: every 4xx/5xx reply is `{"error", "message", "errors": [{"field", "message",
"type"}], "request_id"}` with the offending field named. 503 carries `Retry-After`.
"""


# FastAPI's HTTPException detail when the body cannot even be decoded (invalid UTF-8).
BODY_PARSE_ERROR = "There was an error parsing the body"


def _rid(request: Request) -> str | None:
    return request.scope.get("rodforce", {}).get("request_id")


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app. ``settings`` default to the ``RODFORCE_*`` environment."""
    settings = settings or Settings.from_env()
    log = get_logger()
    log.setLevel(settings.log_level.upper())
    svc = Service(settings, log)
    svc.worker = worker

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        svc.load_example()
        # Warm in the background so /healthz answers at once while /readyz says 503.
        threading.Thread(target=svc.warm_up, name="rodforce-warmup", daemon=True).start()
        try:
            yield
        finally:
            svc.pool.shutdown()

    app = FastAPI(
        title="rodforce", version=VERSION, description=DESCRIPTION, lifespan=lifespan,
        openapi_tags=[
            {"name": "estimate", "description": "Contact forces from centerlines"},
            {"name": "examples", "description": "Built-in example requests"},
            {"name": "simulate", "description": "Nonlinear forward model"},
            {"name": "calibrate", "description": "Bending stiffness from frames with known "
                                                 "loads"},
            {"name": "operations", "description": "Health, readiness, metrics (no key)"},
        ],
        # FastAPI's own /docs and /redoc load Swagger UI, ReDoc and fonts from public
        # CDNs (blank pages without internet): app.pages serves them from the package.
        docs_url=None, redoc_url=None,
    )
    app.state.service = svc
    default_openapi = app.openapi

    def openapi() -> dict:
        """FastAPI's schema, with ``/v1/estimate``'s body documented as the
        ``EstimateRequest`` it is validated as (where it is solved: the route reads it
        as any JSON, which FastAPI would document as an untyped ``Body``)."""
        if app.openapi_schema is None:
            default_openapi()["paths"]["/v1/estimate"]["post"].update(ESTIMATE_BODY)
        return app.openapi_schema

    app.openapi = openapi
    app.include_router(v1)
    app.include_router(examples)
    app.include_router(stream)
    app.include_router(ops)
    app.include_router(pages)
    app.include_router(calibrate_api)
    app.include_router(calibrate_pages)
    mount_static(app)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        return await _api_error(request, errors.invalid(errors.field_errors(exc.errors())))

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        svc.note_invalid(request.scope.setdefault("rodforce", {}), exc)
        return exc.response(_rid(request))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 400 and exc.detail == BODY_PARSE_ERROR:
            # FastAPI's answer to a body json.loads rejects with something else than a
            # JSONDecodeError (found by fuzzing): invalid UTF-8, nesting too deep, an
            # integer of over 4300 digits. The same 422 as any other malformed JSON.
            cause = exc.__cause__
            why = f": {str(cause)[:160]}" if cause is not None and str(cause) else ""
            return await _api_error(request, errors.invalid([{
                "field": "body", "message": f"malformed JSON{why}", "type": "json_invalid"}]))
        kind = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        what = request.url.path if exc.status_code == 404 else request.method
        err = ApiError(exc.status_code, kind, f"{what}: {exc.detail}",
                       headers=dict(exc.headers or {}))
        return err.response(_rid(request))

    routes = frozenset(getattr(r, "path", None)
                       for r in [*app.routes, *v1.routes, *examples.routes, *stream.routes,
                                 *ops.routes, *pages.routes, *calibrate_api.routes,
                                 *calibrate_pages.routes])
    routes -= {None}
    app.add_middleware(ServiceMiddleware, service=svc, routes=routes)
    if settings.cors_origins:
        from fastapi.middleware.cors import CORSMiddleware

        # Added last, so it is outermost: preflight requests are answered before auth.
        app.add_middleware(
            CORSMiddleware, allow_origins=list(settings.cors_origins),
            allow_methods=["GET", "POST"],
            allow_headers=["Content-Type", "X-API-Key", "X-Request-ID"],
            expose_headers=["X-Request-ID", "Retry-After"],
        )
    return app
