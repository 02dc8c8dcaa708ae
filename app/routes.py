"""HTTP routes: ``/v1/*`` (estimate, batch, sequence, simulate, example) and the open ops routes.

The landing page ``/``, the viewer, the docs pages and ``/v1/examples`` are in
:mod:`rodforce.app.pages`."""

from __future__ import annotations

import time
from typing import Any

from fastapi import APIRouter, Body, Request, Response, Security
from fastapi.responses import JSONResponse
from fastapi.security import APIKeyHeader

from rodforce.app import direct, errors, isolate
from rodforce.app.errors import ApiError
from rodforce.app.jsonio import FastJSONRoute
from rodforce.app.schemas import (
    BatchRequest,
    BatchResponse,
    ErrorResponse,
    EstimateRequest,
    EstimateResponse,
    SimulateRequest,
    SimulateResponse,
)
from rodforce.app.sequence_schemas import SequenceRequest, SequenceResponse
from rodforce.app.service import Service, all_finite
from rodforce.errors import InputError

# Documents the header in OpenAPI; the check itself is in app.middleware (before the
# body is read), so an unauthenticated client cannot make the server parse 5 MB.
api_key_doc = APIKeyHeader(
    name="X-API-Key", auto_error=False,
    description="Required on /v1/* when the server sets RODFORCE_API_KEY",
)

_ERR = {"model": ErrorResponse}
ERRORS = {401: _ERR, 413: _ERR, 422: _ERR, 503: _ERR}

# FastJSONRoute: request bodies are parsed by orjson (app.jsonio), with the same result.
v1 = APIRouter(prefix="/v1", dependencies=[Security(api_key_doc)], responses=ERRORS,
               route_class=FastJSONRoute)
ops = APIRouter(tags=["operations"])


def _svc(request: Request) -> Service:
    return request.app.state.service


def _ctx(request: Request) -> dict:
    return request.scope.setdefault("rodforce", {})


def _frames_within_limit(svc: Service, ctx: dict, n: int, noun: str) -> int:
    """``n`` frames, checked against ``MAX_BATCH_FRAMES`` (422 naming ``frames``), and the
    service ready (503 before)."""
    ctx["frames"] = n
    if n > svc.settings.max_batch_frames:
        raise errors.too_large("frames", n, "frames", svc.settings.max_batch_frames,
                               "MAX_BATCH_FRAMES", f"split the run into several {noun}")
    svc.require_ready()
    return n


# /v1/estimate's body is read here and validated where it is solved (Service.estimate_body,
# a worker process): app.main documents it as EstimateRequest all the same.
ESTIMATE_BODY = {"requestBody": {
    "content": {"application/json": {"schema": {"$ref": "#/components/schemas/EstimateRequest"}}},
    "required": True}}


@v1.post("/estimate", response_model=EstimateResponse, tags=["estimate"],
         summary="Contact forces of one frame")
async def estimate(request: Request, body: Any = Body(...)) -> Response:  # noqa: B008
    """Where the instrument touches the wall and how hard, from one centerline."""
    # A JSON body on a ready service is answered before it gets here (app.direct, with
    # the same reply): this route answers the others.
    svc, ctx = _svc(request), _ctx(request)
    ctx.update(frames=1)
    svc.require_ready()
    out, queue_ms = await svc.solve_one(body)
    return direct.reply(ctx, out, queue_ms)  # response_model documents it


@v1.post("/estimate/batch", response_model=BatchResponse, tags=["estimate"],
         summary="Contact forces of several frames of one instrument, in order")
async def estimate_batch(body: BatchRequest, request: Request) -> dict:
    """Each frame is validated and solved on its own: a bad frame gets an error entry
    (with the field named, prefixed ``frames[i].``) and the others are still solved.
    The frames of one batch run one after another on one worker."""
    svc, ctx = _svc(request), _ctx(request)
    t0 = time.perf_counter()
    n = _frames_within_limit(svc, ctx, len(body.frames), "batches")
    # Validating and solving the frames is CPU work: all of it runs on one worker (a
    # worker process, when the service has them).
    (items, nodes, solve_ms), queue_ms = await svc.solve_batch(body, ctx.get("request_id"))
    ctx.update(nodes=nodes, queue_ms=round(queue_ms, 2), solve_ms=round(solve_ms, 2))
    ok = sum(1 for it in items if it["ok"])
    return {"results": items, "succeeded": ok, "failed": n - ok,
            "time_ms": (time.perf_counter() - t0) * 1e3}


@v1.post("/estimate/sequence", response_model=SequenceResponse, tags=["estimate"],
         summary="Contact forces of a recorded sequence, tracked and pooled across frames")
async def estimate_sequence(body: SequenceRequest, request: Request) -> dict:
    """Frames of one instrument in time order. Contacts that persist share their evidence
    across a window of ``tracking.window_frames`` frames (centred, or only earlier ones
    with ``tracking.causal``), each force carries a ``track_id`` that stays with its
    contact, and ``tracks`` lists them. A bad frame gets an error entry (fields prefixed
    ``frames[i].``); the others are still solved, without it. The whole sequence runs on
    one worker."""
    svc, ctx = _svc(request), _ctx(request)
    _frames_within_limit(svc, ctx, len(body.frames), "sequences")
    reply, queue_ms = await svc.solve_sequence(body, ctx.get("request_id"))
    ctx.update(queue_ms=round(queue_ms, 2), solve_ms=round(reply["time_ms"], 2))
    return reply


@v1.post("/simulate", response_model=SimulateResponse, tags=["simulate"],
         summary="Nonlinear forward model: the shape under given loads")
async def simulate(body: SimulateRequest, request: Request) -> dict:
    """Equilibrium of a clamped rod under point loads (``rodforce.solver.simulate.rod``), run in a
    child process that is stopped at ``time_limit_ms`` (capped by the server's
    ``RODFORCE_MAX_TIME_LIMIT_MS``)."""
    svc, ctx = _svc(request), _ctx(request)
    s = svc.settings
    ctx.update(nodes=body.n_nodes, frames=1)
    if body.n_nodes > s.max_nodes:
        raise errors.too_large("n_nodes", body.n_nodes, "nodes", s.max_nodes, "MAX_NODES")
    if len(body.loads) > s.max_loads:
        raise errors.too_large("loads", len(body.loads), "loads", s.max_loads, "MAX_LOADS")
    svc.require_ready()
    asked = body.time_limit_ms
    limit_ms = s.max_time_limit_ms if asked is None else min(asked, s.max_time_limit_ms)
    t0 = time.perf_counter()
    try:
        result, queue_ms = await svc.run("simulate", isolate.simulate_isolated,
                                         body.to_spec(), limit_ms / 1e3)
    except InputError as exc:
        svc.metrics.frames.labels("simulate", "invalid").inc()
        raise errors.from_input_error(exc) from None
    except isolate.ChildTimeout:
        svc.metrics.frames.labels("simulate", "invalid").inc()
        raise errors.invalid([{
            "field": "time_limit_ms",
            "message": f"the simulation did not finish within {limit_ms:g} ms; use fewer "
                       "loads or table rows, a shorter rod, or a larger time limit",
            "type": "time_limit",
        }]) from None
    except isolate.ChildUnavailable as exc:
        svc.log.error("simulator unavailable", extra={"error": str(exc)[:300]})
        raise ApiError(503, "simulator_unavailable",
                       f"simulate: the simulator cannot be started on this server ({exc}); "
                       "see the server log",
                       headers={"Retry-After": str(s.retry_after_s)}) from None
    except (isolate.ChildCrashed, RuntimeError) as exc:
        svc.metrics.frames.labels("simulate", "invalid").inc()
        svc.log.warning("simulation failed", extra={"error": str(exc)[:300]})
        raise errors.invalid([{"field": "rod", "message": f"the simulation failed: {exc}",
                               "type": "solve_failed"}]) from None
    solve_s = time.perf_counter() - t0
    ctx.update(queue_ms=round(queue_ms, 2), solve_ms=round(solve_s * 1e3 - queue_ms, 2))
    if not all_finite(result):
        raise errors.invalid([{"field": "loads", "message": "the simulation diverged "
                               "(non-finite values); reduce the loads", "type": "solve_failed"}])
    svc.metrics.frames.labels("simulate", "ok").inc()
    svc.metrics.solver_time.labels("simulate", "nonlinear").observe(solve_s)
    return result


@v1.get("/example", response_model=EstimateRequest, response_model_exclude_unset=True,
        tags=["estimate"], summary="The built-in example request (POST it to /v1/estimate)")
async def example(request: Request) -> dict:
    """The server's example frame (``RODFORCE_EXAMPLE_FILE``); by default the first of
    ``GET /v1/examples``, ``frame_known``."""
    svc = _svc(request)
    if svc.example is None:
        raise ApiError(404, "not_found",
                       "example: no built-in example on this server (RODFORCE_EXAMPLE_FILE)")
    return svc.example


@ops.get("/healthz", summary="Liveness: the process answers")
async def healthz() -> dict:
    return {"status": "ok"}


@ops.get("/readyz", summary="Readiness: solvers imported and warmed (in every worker process)",
         responses={503: {"description": "Still warming up (or warm-up failed)"}})
async def readyz(request: Request):
    svc = _svc(request)
    if svc.pool.closed or not svc.ready.is_set():
        status = "failed" if svc.warmup_error else "warming_up"
        status = "shutting_down" if svc.pool.closed else status
        body = {"status": status, "error": svc.warmup_error}
        if status == "warming_up":  # this process's solvers, or the worker processes
            body["waiting_for"] = svc.waiting_for
        return JSONResponse(body, status_code=503,
                            headers={"Retry-After": str(svc.settings.retry_after_s)})
    from rodforce.solver.methods.estimate import METHODS

    return {"status": "ready", "methods": sorted(METHODS), "warmup_ms": svc.warmup_ms,
            "workers": svc.pool.workers, "queue_size": svc.pool.queue_size,
            "admission_wait_ms": svc.settings.admission_wait_ms,
            "worker_kind": svc.settings.worker_kind,
            "processes": svc.pool.processes() if svc.pool.has_processes else []}


@ops.get("/metrics", summary="Prometheus metrics", response_class=Response)
async def metrics(request: Request) -> Response:
    m = _svc(request).metrics
    return Response(m.render(), media_type=m.content_type)
