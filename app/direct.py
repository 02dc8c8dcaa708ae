"""``POST /v1/estimate`` without FastAPI's request path (issue 23: HTTP overhead).

A single frame's HTTP overhead is what the service spends on it outside the solve. On
FastAPI's path the main process builds a ``Request``, resolves the route's dependencies,
parses the 532-point body and pickles the parsed object to the worker process (about
half of that overhead). Here :class:`rodforce.app.middleware.ServiceMiddleware` hands the
body it has already read, as bytes, to the worker, which parses, validates, solves and
writes the reply (:meth:`rodforce.app.service.Service.estimate_raw`); this module sends
that reply.

The replies are FastAPI's own, by construction:

- only what FastAPI reads as JSON comes here: a non-empty body whose ``Content-Type`` is
  ``application/json`` (with or without parameters) on a ready service (:func:`takes`);
  everything else (another type, no type, an empty body, a service warming up or
  stopping) goes to the route;
- the worker parses with :func:`rodforce.app.jsonio.loads`, as the route does; a body
  it cannot parse is handed back to the route (the app parses it again and words the
  error as it always has), so the malformed-JSON replies are the route's;
- a parsed body is validated and solved by the same
  :meth:`~rodforce.app.service.Service.estimate_body` the route calls, and the reply
  (:func:`reply`, shared with the route) and its errors (``ApiError.response``, as the
  app's exception handler sends them) are the same objects.
"""

from __future__ import annotations

from starlette.responses import Response

from rodforce.app.errors import ApiError
from rodforce.app.jsonio import json_reply
from rodforce.app.service import FrameOutcome, Service

JSON_TYPE = b"application/json"


def takes(headers: dict[str, bytes], body: bytes | None) -> bool:
    """Whether a ``POST /v1/estimate`` can be answered here: a non-empty body declared
    ``application/json`` (lower-case header names, as the middleware keeps them)."""
    if not body:
        return False
    ctype = headers.get("content-type")
    return ctype is not None and ctype.split(b";", 1)[0].strip().lower() == JSON_TYPE


def reply(ctx: dict, out: FrameOutcome, queue_ms: float) -> Response:
    """The reply of a solved frame, its figures noted in the request's log context
    ``ctx``; raises the frame's :class:`ApiError` when it failed."""
    ctx.update(queue_ms=round(queue_ms, 2), solve_ms=round(out.solve_ms, 2))
    if out.nodes:
        ctx.update(nodes=out.nodes)
    if out.method:
        ctx.update(method=out.method)
    if out.error is not None:
        raise out.error
    # Already the validated EstimateResponse as JSON (app.render, written by the worker).
    return json_reply(out.content)


async def estimate(svc: Service, body: bytes, scope, receive, send, ctx: dict) -> bool:
    """Answer ``POST /v1/estimate`` with ``body``: True when the reply was sent, False
    when the route must answer (the service is not ready, or the body does not parse)."""
    if svc.pool.closed or not svc.ready.is_set():
        return False
    ctx.update(frames=1)
    try:
        out, queue_ms = await svc.solve_one(body, raw=True)
        if out is None:
            return False
        response = reply(ctx, out, queue_ms)
    except ApiError as err:
        svc.note_invalid(ctx, err)
        response = err.response(ctx.get("request_id"))
    await response(scope, receive, send)
    return True
