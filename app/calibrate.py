"""Stiffness calibration on the service: ``POST /v1/calibrate`` and the page
``/viewer/calibrate``.

The request and reply are :mod:`rodforce.app.calibration_schemas` (shared with
``rodforce calibrate``); the solve runs on the service's worker pool like every other.
Bad input gets a 422 whose fields name the frame (``frames[1].loads[0].s_mm``).
"""

from __future__ import annotations

import time

from fastapi import APIRouter, Request, Security
from fastapi.responses import FileResponse

from rodforce.app import errors
from rodforce.app.calibration_schemas import CalibrateRequest, CalibrateResponse, CalibrationRefused
from rodforce.app.calibration_schemas import solve as solve_calibration
from rodforce.app.errors import ApiError
from rodforce.app.routes import ERRORS, api_key_doc
from rodforce.app.viewer import STATIC_DIR
from rodforce.errors import SOLVE_FAILURES

CALIBRATE_PAGE = STATIC_DIR / "calibrate.html"
"""The page (a static file, so that ``/static/calibrate.html`` serves it too: it stays open
when the server requires an API key)."""

calibrate_api = APIRouter(prefix="/v1", dependencies=[Security(api_key_doc)], responses=ERRORS,
                          tags=["calibrate"])
calibrate_pages = APIRouter(include_in_schema=False)


def run_calibration(svc, body: CalibrateRequest) -> tuple[dict | None, ApiError | None, float]:
    """Solve on a worker: ``(reply, error, solve ms)``; never raises for the frame's input."""
    t0 = time.perf_counter()
    try:
        reply = solve_calibration(body, svc.settings.max_nodes)
        err = None
    except CalibrationRefused as exc:
        reply, err = None, errors.invalid(exc.errors)
    except SOLVE_FAILURES as exc:
        svc.log.warning("calibration failed", extra={"error": type(exc).__name__})
        reply, err = None, errors.invalid([{
            "field": "frames", "type": "solve_failed",
            "message": f"these frames could not be calibrated: {exc or type(exc).__name__}"}])
    ms = (time.perf_counter() - t0) * 1e3
    svc.metrics.frames.labels("calibrate", "ok" if err is None else "invalid").inc(
        len(body.frames))
    if err is None:
        svc.metrics.solver_time.labels("calibrate", reply["profile"]["kind"]).observe(ms / 1e3)
    return reply, err, ms


@calibrate_api.post("/calibrate", response_model=CalibrateResponse,
                    response_model_exclude_unset=True,
                    summary="A wire's bending stiffness profile from frames with known loads")
async def calibrate(body: CalibrateRequest, request: Request) -> dict:
    """Frames of one wire, each with the loads that bend it known (position from the tip,
    force vector in the points' frame): the profile EI(s) (constant, soft tip or table)
    with 95 % intervals, the fit of each frame, and warnings where the frames cannot
    determine it. The whole request runs on one worker."""
    svc = request.app.state.service
    ctx = request.scope.setdefault("rodforce", {})
    n = len(body.frames)
    ctx["frames"] = n
    if n > svc.settings.max_batch_frames:
        raise errors.too_large("frames", n, "frames", svc.settings.max_batch_frames,
                               "MAX_BATCH_FRAMES", "calibrate with fewer frames")
    svc.require_ready()
    (reply, err, ms), queue_ms = await svc.run("calibrate", run_calibration, svc, body)
    ctx.update(queue_ms=round(queue_ms, 2), solve_ms=round(ms, 2))
    if err is not None:
        raise err
    return reply


@calibrate_pages.get("/viewer/calibrate")
async def calibrate_page() -> FileResponse:
    """The calibration page: post a calibration request, see EI(s) with its band and
    each frame's fit."""
    return FileResponse(CALIBRATE_PAGE, media_type="text/html; charset=utf-8")
