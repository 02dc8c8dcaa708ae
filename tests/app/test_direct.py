"""``POST /v1/estimate`` without FastAPI's request path (app.direct): the replies are the
route's, and the route answers what the direct path does not take."""

from __future__ import annotations

import asyncio
import copy
import json
import logging

import pytest

from rodforce.app import direct
from rodforce.app.service import Service
from rodforce.app.settings import Settings

# FastAPI reads this type as JSON, app.direct leaves it to the route: the same body sent
# both ways gives the route's reply and the direct path's.
ROUTE_JSON = "application/vnd.rodforce+json"


def _without_times(obj):
    if isinstance(obj, dict):
        return {k: _without_times(v) for k, v in obj.items() if not k.endswith("time_ms")}
    if isinstance(obj, list):
        return [_without_times(v) for v in obj]
    return obj


def _too_few(b: dict) -> None:
    b["centerline"]["points"] = b["centerline"]["points"][:5]


def _string_coordinate(b: dict) -> None:
    b["centerline"]["points"][3][1] = "abc"


def _nan(b: dict) -> bytes:
    b["centerline"]["points"][7][0] = float("nan")
    return json.dumps(b).encode()  # NaN token: json.loads reads it, the model refuses it


BODIES = {
    "known": None,
    "too_few_points": _too_few,
    "string_coordinate": _string_coordinate,
    "nan_token": _nan,
    "not_an_object": b"[1, 2, 3]",
    "malformed": b'{"centerline": ',
    "trailing_comma": b'{"centerline": {"points": [[0, 0],]}}',
    "invalid_utf8": b'{"a": "\xff\xfe"}',
    "too_deep": b"[" * 100_000 + b"]" * 100_000,
}


def _body(name: str, known: dict) -> bytes:
    what = BODIES[name]
    if isinstance(what, bytes):
        return what
    b = copy.deepcopy(known)
    out = what(b) if what is not None else None
    return out if isinstance(out, bytes) else json.dumps(b).encode()


@pytest.fixture
def calls(monkeypatch) -> list:
    """The bodies the direct path parsed, and whether they parsed."""
    seen: list = []
    real = Service.estimate_raw

    def spy(self, raw):
        out = real(self, raw)
        seen.append(out is not None)
        return out

    monkeypatch.setattr(Service, "estimate_raw", spy)
    return seen


@pytest.mark.parametrize("name", list(BODIES))
def test_the_direct_reply_is_the_routes(client, known, calls, name):
    body = _body(name, known)
    rid = {"X-Request-ID": f"direct-{name}"}
    fast = client.post("/v1/estimate", content=body,
                       headers={"Content-Type": "application/json", **rid})
    assert len(calls) == 1  # the direct path took it
    route = client.post("/v1/estimate", content=body, headers={"Content-Type": ROUTE_JSON, **rid})
    assert len(calls) == 1  # and left the other type to the route
    assert fast.status_code == route.status_code
    assert fast.headers["content-type"] == route.headers["content-type"] == "application/json"
    assert fast.headers["x-request-id"] == route.headers["x-request-id"] == rid["X-Request-ID"]
    if fast.status_code == 200:
        assert _without_times(fast.json()) == _without_times(route.json())
    else:
        assert fast.status_code == 422 and fast.content == route.content
    # The bodies that do not parse were handed back to the route, which worded the error.
    assert calls == [name not in ("malformed", "trailing_comma", "invalid_utf8", "too_deep")]


def _rejected_invalid(client) -> float:
    for line in client.get("/metrics").text.splitlines():
        if line.startswith('rodforce_rejections_total{reason="invalid"}'):
            return float(line.split()[-1])
    return 0.0


@pytest.mark.parametrize("name", ["too_few_points", "malformed"])
def test_a_refused_body_is_counted_and_logged_once(client, known, name):
    records: list[logging.LogRecord] = []

    class Capture(logging.Handler):
        def emit(self, record):
            records.append(record)

    log = logging.getLogger("rodforce")
    handler = Capture()
    before = _rejected_invalid(client)
    log.addHandler(handler)
    try:
        r = client.post("/v1/estimate", content=_body(name, known),
                        headers={"Content-Type": "application/json"})
    finally:
        log.removeHandler(handler)
    assert r.status_code == 422
    assert _rejected_invalid(client) == before + 1
    [line] = [rec for rec in records if rec.getMessage() == "request"]
    want = "centerline.points" if name == "too_few_points" else "body"
    assert line.error_fields == [want] and line.status == 422 and line.frames == 1


@pytest.mark.parametrize("ctype, body, taken", [
    (b"application/json", b"{}", True),
    (b"application/json; charset=utf-8", b"{}", True),
    (b"Application/JSON", b"{}", True),
    (b"application/json", b"", False),  # the route says the body is missing
    (b"application/vnd.rodforce+json", b"{}", False),
    (b"text/plain", b"{}", False),
    (b"application/jsonx", b"{}", False),
    (None, b"{}", False),  # FastAPI reads a body without a type as JSON: the route does
])
def test_what_the_direct_path_takes(ctype, body, taken):
    headers = {} if ctype is None else {"content-type": ctype}
    assert direct.takes(headers, body) is taken


def test_a_service_that_is_not_ready_is_left_to_the_route():
    """Warming up (or stopping), the route answers: it refuses a malformed body with its
    422 before it says 503, as it always has."""
    svc = Service(Settings(workers=1, worker_kind="threads"), logging.getLogger("test"))
    sent: list = []

    async def send(message):
        sent.append(message)

    assert asyncio.run(direct.estimate(svc, b"{}", {}, None, send, {})) is False
    assert sent == []
