"""Serving: API key, CORS, body limit, bounded pool (503), worker failures."""

from __future__ import annotations

import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from rodforce.app import middleware
from rodforce.errors import InputError
from tests.helpers import fields_of, running_app

KEY = "correct-horse-battery-staple"  # a key is a token: letters, digits, -._~


@pytest.fixture(scope="module")
def keyed():
    with running_app(workers=1, api_key=KEY) as c:
        yield c


def test_api_key_is_required_on_v1(keyed, known, monkeypatch):
    calls = []
    real = middleware.hmac.compare_digest
    monkeypatch.setattr(middleware.hmac, "compare_digest",
                        lambda a, b: calls.append((a, b)) or real(a, b))
    r = keyed.post("/v1/estimate", json=known)
    assert r.status_code == 401 and r.json()["message"] == "X-API-Key: missing API key"
    assert "WWW-Authenticate" in r.headers
    r = keyed.post("/v1/estimate", json=known, headers={"X-API-Key": KEY + "x"})
    assert r.status_code == 401 and fields_of(r.json()) == ["X-API-Key"]
    assert calls == [((KEY + "x").encode(), KEY.encode())]  # constant-time comparison
    assert keyed.get("/v1/example").status_code == 401
    assert keyed.get("/v1/anything").status_code == 401  # no probing behind the key
    r = keyed.post("/v1/estimate", json=known, headers={"X-API-Key": KEY})
    assert r.status_code == 200


def test_health_readiness_metrics_and_docs_stay_open(keyed):
    for path in ("/healthz", "/readyz", "/metrics", "/openapi.json", "/docs"):
        assert keyed.get(path).status_code == 200, path


def test_unauthenticated_body_is_not_read(keyed):
    # Refused on the header alone: even an oversized body gets 401, not 413.
    r = keyed.post("/v1/estimate", content=b"x" * (6 * 1024 * 1024),
                   headers={"Content-Type": "application/json"})
    assert r.status_code == 401


def test_cors_is_off_by_default(client):
    r = client.options("/v1/estimate", headers={
        "Origin": "https://viewer.example", "Access-Control-Request-Method": "POST"})
    assert "access-control-allow-origin" not in r.headers


def test_cors_when_configured():
    with running_app(workers=1, cors_origins=("https://viewer.example",)) as c:
        pre = {"Access-Control-Request-Method": "POST",
               "Access-Control-Request-Headers": "content-type,x-api-key"}
        r = c.options("/v1/estimate", headers={"Origin": "https://viewer.example", **pre})
        assert r.headers["access-control-allow-origin"] == "https://viewer.example"
        r = c.options("/v1/estimate", headers={"Origin": "https://evil.example", **pre})
        assert "access-control-allow-origin" not in r.headers


@pytest.fixture(scope="module")
def small_body():
    with running_app(workers=1, max_body_mb=0.005) as c:  # 5 KiB
        yield c


def test_body_over_the_limit_is_413_by_content_length(small_body, known):
    r = small_body.post("/v1/estimate", json=known)  # ~10 KB
    assert r.status_code == 413
    assert r.json()["error"] == "payload_too_large" and fields_of(r.json()) == ["body"]
    assert "RODFORCE_MAX_BODY_MB" in r.json()["message"]


def test_body_over_the_limit_is_413_when_streamed(small_body, known):
    data = json.dumps(known).encode()

    def chunks():  # no Content-Length: the service must count
        for i in range(0, len(data), 1000):
            yield data[i:i + 1000]

    r = small_body.post("/v1/estimate", content=chunks(),
                        headers={"Content-Type": "application/json"})
    assert r.status_code == 413


def test_body_under_the_limit_passes(small_body, known):
    known["centerline"]["points"] = known["centerline"]["points"][::8]
    known["contacts"]["known_positions_mm"] = [47.6]
    assert len(json.dumps(known)) < 5 * 1024
    assert small_body.post("/v1/estimate", json=known).status_code == 200


def test_full_queue_gives_503_with_retry_after(known):
    with running_app(workers=1, queue_size=1, retry_after_s=2) as c:
        svc = c.app.state.service
        gate = threading.Event()
        blockers = [svc.pool.submit(gate.wait, 30) for _ in range(2)]  # worker + queue
        try:
            r = c.post("/v1/estimate", json=known)
            assert r.status_code == 503
            assert r.headers["retry-after"] == "2" and r.json()["error"] == "overloaded"
            r = c.post("/v1/estimate/batch", json={"frames": [{"centerline": known["centerline"]}],
                                                   "contacts": known["contacts"]})
            assert r.status_code == 503
            metrics = c.get("/metrics").text
            assert 'rodforce_rejections_total{reason="queue_full"} 2.0' in metrics
            assert "rodforce_solves_queued 1.0" in metrics
        finally:
            gate.set()
        for b in blockers:
            b.result(timeout=10)
        assert c.post("/v1/estimate", json=known).status_code == 200


def test_concurrent_requests_beyond_capacity_get_503(known):
    # No admission wait: the two beyond the slots are refused at once, whatever the timing
    # (tests/app/test_admission.py has the wait).
    with running_app(workers=1, queue_size=1, admission_wait_ms=0) as c:
        svc = c.app.state.service
        real = svc.estimate_fn

        def slow(problem):
            time.sleep(0.4)
            return real(problem)

        svc.estimate_fn = slow
        with ThreadPoolExecutor(4) as ex:
            codes = sorted(ex.map(lambda _: c.post("/v1/estimate", json=known).status_code,
                                  range(4)))
    assert codes == [200, 200, 503, 503]


@pytest.fixture(scope="module")
def single():
    with running_app(workers=1) as c:
        yield c


@pytest.mark.parametrize(("exc", "status", "field"), [
    (RuntimeError("no feasible forces for this support"), 422, "solver"),
    (ZeroDivisionError("float division by zero"), 422, "solver"),
    (InputError("contacts.search_range_mm", "empty after clipping"), 422,
     "contacts.search_range_mm"),
    (KeyError("bug"), 500, None),
])
def test_a_failing_solve_does_not_kill_the_worker(single, known, exc, status, field):
    svc = single.app.state.service
    real = svc.estimate_fn

    def failing(problem):
        raise exc

    svc.estimate_fn = failing
    try:
        r = single.post("/v1/estimate", json=known)
    finally:
        svc.estimate_fn = real
    assert r.status_code == status
    if field:
        assert fields_of(r.json()) == [field]
    else:
        assert r.json()["error"] == "internal_error"
        assert "bug" not in r.json()["message"]  # no internals leak to the client
    assert single.post("/v1/estimate", json=known).status_code == 200


def test_not_ready_gives_503(single, known):
    ready = single.app.state.service.ready
    ready.clear()
    try:
        r = single.post("/v1/estimate", json=known)
        assert r.status_code == 503 and r.json()["error"] == "not_ready"
        assert r.headers["retry-after"] == "1"
        assert single.get("/readyz").status_code == 503
        assert single.get("/healthz").status_code == 200
    finally:
        ready.set()
