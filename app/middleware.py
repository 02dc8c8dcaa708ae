"""The service's ASGI middleware: request id, API key, body limit, metrics, log line.

Order inside one request, and why:

1. a request id (the client's ``X-Request-ID`` if it is sane, else a new one), echoed
   in the reply;
2. the API key, when configured, for everything but the open paths (health,
   readiness, metrics, docs) - checked before the body is read, and for a WebSocket
   (``/v1/stream``) before the handshake is accepted. A WebSocket handshake's ``Origin``
   is checked first (the CORS allow-list does not apply to WebSockets: a browser opens
   one from any page without asking), and its key may come as the subprotocol
   ``key.<API key>``, since a browser cannot set ``X-API-Key`` on a WebSocket;
3. the body limit: ``Content-Length`` above it is refused unread, and a body without
   one (chunked) is counted while it streams in and refused as soon as it passes the
   limit. The accepted body is then replayed to the app;
3b. admission: a POST that needs a solver slot while every slot is taken waits here for
   one (up to ``RODFORCE_ADMISSION_WAIT_MS``, :mod:`rodforce.app.admission`) and gets
   its 503 when none frees, before the app parses and validates the body;
4. the app; an exception escaping it becomes a JSON 500 (never a traceback). A JSON
   ``POST /v1/estimate`` is answered by :mod:`rodforce.app.direct` instead, without
   FastAPI's request path, whenever its body parses (the app answers the others);
5. metrics by route template and one JSON log line.
"""

from __future__ import annotations

import hmac
import json
import re
import time
import uuid
from urllib.parse import urlsplit

from rodforce.app import direct
from rodforce.app.errors import ApiError
from rodforce.app.service import Service

OPEN_PATHS = frozenset({"/", "/healthz", "/readyz", "/metrics", "/docs", "/docs/oauth2-redirect",
                        "/redoc", "/openapi.json", "/viewer", "/viewer/calibrate",
                        "/favicon.ico"})
# The pages' own assets (scripts, styles, fonts) carry no data: open like the pages.
OPEN_PREFIXES = ("/static/",)
_REQUEST_ID_RE = re.compile(r"^[A-Za-z0-9._:-]{1,64}$")
# Routes that need a solver slot (the name used in their 503 message).
SOLVE_PATHS = {"/v1/estimate": "estimate", "/v1/estimate/batch": "estimate/batch",
               "/v1/simulate": "simulate"}
# The WebSocket subprotocol of /v1/stream, and the prefix of the one that carries the
# key: ``Sec-WebSocket-Protocol: rodforce, key.<API key>`` (the server selects
# ``rodforce``, never echoes the key).
SUBPROTOCOL = "rodforce"
KEY_PROTOCOL_PREFIX = "key."
# A page's Origin is http(s); the WebSocket it opens to its own server is ws(s).
_WS_SCHEME = {"http": "ws", "https": "wss"}
_DEFAULT_PORT = {"ws": 80, "wss": 443}
MAX_ORIGIN_SHOWN = 100  # characters of a refused Origin quoted in the 403


class ServiceMiddleware:
    """Pure ASGI middleware (no per-request task or body copy beyond the limit check)."""

    def __init__(self, app, service: Service, routes: frozenset[str]):
        self.app = app
        self.svc = service
        self.routes = routes
        key = service.settings.api_key
        self.key = key.encode() if key else None
        self.limit = service.settings.max_body_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] == "websocket":
            await self._websocket(scope, receive, send)
            return
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = _headers(scope)
        rid = _request_id(headers)
        ctx = {"request_id": rid}
        scope["rodforce"] = ctx
        state = {"status": 500, "started": False}

        async def send_wrapper(message):
            if message["type"] == "http.response.start":
                state["status"], state["started"] = message["status"], True
                message = {**message, "headers": [*message.get("headers", []),
                                                  (b"x-request-id", rid.encode())]}
            await send(message)

        m = self.svc.metrics
        m.http_in_flight.inc()
        t0 = time.perf_counter()
        try:
            await self._handle(scope, receive, send_wrapper, headers, ctx)
        except Exception:
            self.svc.log.exception("unhandled error", extra={"request_id": rid})
            if not state["started"]:
                err = ApiError(500, "internal_error", "internal error; see the server log")
                await _reply(send_wrapper, err, rid)
        finally:
            m.http_in_flight.dec()
            elapsed = time.perf_counter() - t0
            path = scope.get("path", "")
            route = path if path in self.routes else "other"
            m.requests.labels(route, scope.get("method", ""), str(state["status"])).inc()
            m.latency.labels(route).observe(elapsed)
            self._log(scope, state["status"], elapsed, ctx)

    async def _handle(self, scope, receive, send, headers, ctx):
        rid = ctx["request_id"]
        if (err := self._unauthorized(scope, headers)) is not None:
            await _reply(send, err, rid)
            return
        body = None
        if scope.get("method") in ("POST", "PUT", "PATCH"):
            read = await self._read_body(receive, send, headers, rid)
            if read is None:
                return
            body, receive = read
        what = SOLVE_PATHS.get(scope.get("path", ""))
        if what is None or scope.get("method") != "POST":
            await self.app(scope, receive, send)
            return
        pool, admission = self.svc.pool, self.svc.admission
        full = lambda: pool.full  # noqa: E731
        if pool.full and not await admission.admit(full):
            # Turned away before the body is parsed and validated: under overload the
            # event loop would otherwise spend its time - and the GIL the solver threads
            # need - on frames it then refuses (load test: 41.5 instead of 52.8 frames/s).
            await _reply(send, self.svc.busy(what), rid)
            return
        try:
            if what == "estimate" and direct.takes(headers, body):
                if await direct.estimate(self.svc, body, scope, receive, send, ctx):
                    return
            await self.app(scope, receive, send)
        finally:
            admission.wake_if_free(full)

    def _unauthorized(self, scope, headers) -> ApiError | None:
        """The 401 for a missing or wrong API key (None: the key is fine or not needed).

        ``X-API-Key``; for a WebSocket without that header, the key of its offered
        subprotocols (``key.<API key>``), named ``Sec-WebSocket-Protocol`` in the reply.
        """
        path = scope.get("path", "")
        if self.key is None or path in OPEN_PATHS or path.startswith(OPEN_PREFIXES):
            return None
        given, where = headers.get("x-api-key"), "X-API-Key"
        if given is None and scope["type"] == "websocket":
            offered = offered_key(scope.get("subprotocols") or ())
            if offered is not None:
                given, where = offered.encode("utf-8"), "Sec-WebSocket-Protocol"
        if given is not None and hmac.compare_digest(given, self.key):
            return None
        self.svc.metrics.rejections.labels("unauthorized").inc()
        what = "missing" if given is None else "wrong"
        return ApiError(
            401, "unauthorized", f"{where}: {what} API key",
            [{"field": where, "message": f"{what} API key", "type": "auth"}],
            headers={"WWW-Authenticate": 'ApiKey header="X-API-Key"'},
        )

    def _foreign_origin(self, scope, headers) -> ApiError | None:
        """The 403 for a WebSocket handshake from a page of another origin (None: allowed).

        Browsers send ``Origin`` on every WebSocket handshake and apply no CORS check to
        it, so without this any page a user opens could stream to the service. Allowed:
        no ``Origin`` (not a browser), the server's own origin, and the origins of
        ``RODFORCE_CORS_ORIGINS``.
        """
        raw = headers.get("origin")
        if raw is None:
            return None
        origin = raw.decode("latin-1")
        host = headers.get("host")
        if origin_allowed(origin, None if host is None else host.decode("latin-1"),
                          scope.get("scheme", "ws"), self.svc.settings.cors_origins):
            return None
        self.svc.metrics.rejections.labels("forbidden_origin").inc()
        shown = origin[:MAX_ORIGIN_SHOWN]
        return ApiError(
            403, "forbidden_origin",
            f"Origin: {shown} may not open a stream here (not this server's origin nor "
            "one of RODFORCE_CORS_ORIGINS)",
            [{"field": "Origin", "message": "not an allowed origin", "type": "origin"}],
        )

    async def _websocket(self, scope, receive, send):
        """A WebSocket handshake (``/v1/stream``): request id, ``Origin`` and API key,
        checked before the app can accept the connection. A refused handshake gets its
        HTTP reply (403 for the origin, the same 401 as HTTP for the key) where the server
        supports the ASGI denial response (uvicorn, the test client), else a plain close,
        which the server turns into HTTP 403."""
        headers = _headers(scope)
        rid = _request_id(headers)
        scope["rodforce"] = {"request_id": rid}
        err = self._foreign_origin(scope, headers) or self._unauthorized(scope, headers)
        if err is None:
            await self.app(scope, receive, send)
            return
        self.svc.log.info("websocket refused", extra={
            "request_id": rid, "path": scope.get("path"), "status": err.status})
        if "websocket.http.response" in (scope.get("extensions") or {}):
            await _reply(send, err, rid, kind="websocket.http.response")
        else:
            await send({"type": "websocket.close", "code": 1008})

    async def _read_body(self, receive, send, headers, rid):
        """The whole body and a ``receive`` that replays it as one message; None if
        refused (reply sent)."""
        cl = headers.get("content-length")
        if cl is not None:
            try:
                declared = int(cl)
                if declared < 0:
                    raise ValueError
            except ValueError:
                await _reply(send, ApiError(400, "bad_request",
                                            "Content-Length: not a valid length"), rid)
                return None
            if declared > self.limit:
                await self._too_large(send, rid)
                return None
        chunks, size = [], 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return None
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.limit:
                await self._too_large(send, rid)
                return None
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        sent = False

        async def replay():
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        return body, replay

    async def _too_large(self, send, rid):
        self.svc.metrics.rejections.labels("body_too_large").inc()
        mb = self.svc.settings.max_body_mb
        await _reply(send, ApiError(
            413, "payload_too_large",
            f"body: larger than the limit of {mb:g} MB (RODFORCE_MAX_BODY_MB)",
            [{"field": "body", "message": f"larger than {mb:g} MB", "type": "too_large"}],
            # The rest of the body stays unread: the connection cannot be reused.
            headers={"Connection": "close"},
        ), rid)

    def _log(self, scope, status, elapsed, ctx):
        fields = {
            "request_id": ctx.get("request_id"),
            "method": scope.get("method"),
            "path": scope.get("path"),
            "status": status,
            "duration_ms": round(elapsed * 1e3, 2),
        }
        for k in ("queue_ms", "solve_ms", "nodes", "frames", "error_fields"):
            if ctx.get(k) is not None:
                fields[k] = ctx[k]
        if ctx.get("method"):
            fields["solver_method"] = ctx["method"]
        level = 30 if status >= 500 and scope.get("path") != "/readyz" else 20
        self.svc.log.log(level, "request", extra=fields)


def _headers(scope) -> dict[str, bytes]:
    return {k.decode("latin-1").lower(): v for k, v in scope.get("headers", [])}


def offered_key(subprotocols) -> str | None:
    """The API key of the first offered subprotocol ``key.<API key>``, if any."""
    for p in subprotocols:
        if p.startswith(KEY_PROTOCOL_PREFIX):
            return p[len(KEY_PROTOCOL_PREFIX):]
    return None


def _host_port(netloc: str, scheme: str) -> tuple[str, int] | None:
    """``(host, port)`` of ``host[:port]`` (the scheme's default port), None if malformed."""
    try:
        parts = urlsplit("//" + netloc)
        port = parts.port
    except ValueError:  # a port that is not a number, an unclosed IPv6 bracket
        return None
    if not parts.hostname:
        return None
    return parts.hostname, port or _DEFAULT_PORT[scheme]


def origin_allowed(origin: str, host: str | None, scheme: str,
                   allowed: tuple[str, ...]) -> bool:
    """Whether a WebSocket handshake with this ``Origin`` may proceed.

    Parameters
    ----------
    origin : the handshake's ``Origin`` header (``scheme://host[:port]``, or ``null``).
    host : its ``Host`` header (None if absent).
    scheme : the connection's scheme, ``ws`` or ``wss`` (``wss`` behind a TLS proxy
        whose ``X-Forwarded-Proto`` uvicorn trusts).
    allowed : ``RODFORCE_CORS_ORIGINS``; ``*`` allows every origin, as it does for CORS.

    Returns
    -------
    bool
        True for the server's own origin (same host and port, http with ws, https with
        wss) and for the allowed ones (compared as CORS does, the exact origin, here
        without regard to case or a trailing ``/``).
    """
    norm = origin.strip().rstrip("/").lower()
    if "*" in allowed or norm in {a.strip().rstrip("/").lower() for a in allowed}:
        return True
    try:
        parts = urlsplit(norm)
    except ValueError:  # an unclosed IPv6 bracket
        return False
    if host is None or _WS_SCHEME.get(parts.scheme) != scheme:
        return False
    mine = _host_port(host, scheme)
    return mine is not None and _host_port(parts.netloc, scheme) == mine


def _request_id(headers: dict[str, bytes]) -> str:
    """The client's ``X-Request-ID`` if it is sane, else a new one."""
    rid = headers.get("x-request-id", b"").decode("latin-1")
    return rid if _REQUEST_ID_RE.match(rid) else uuid.uuid4().hex


async def _reply(send, err: ApiError, rid: str, kind: str = "http.response") -> None:
    """Send ``err`` as a JSON reply (``kind`` "websocket.http.response": the denial of a
    WebSocket handshake, which carries the request id itself)."""
    body = json.dumps(err.body(rid)).encode()
    hdrs = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    hdrs += [(k.lower().encode(), v.encode()) for k, v in err.headers.items()]
    if kind != "http.response":
        hdrs.append((b"x-request-id", rid.encode()))
    await send({"type": f"{kind}.start", "status": err.status, "headers": hdrs})
    await send({"type": f"{kind}.body", "body": body})
