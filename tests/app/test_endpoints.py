"""The routes through FastAPI's TestClient: results, inputs, ops routes, logs, metrics."""

from __future__ import annotations

import copy
import json
import logging

import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families

from rodforce.app.jsonlog import LOGGER_NAME, JsonFormatter
from rodforce.solver.simulate.rod import simulate_from_dict


def _forces(reply: dict) -> np.ndarray:
    return np.array([f["force_mN"] for f in reply["forces"]])


def test_estimate_known_matches_the_nonlinear_simulator(client, known, truth):
    r = client.post("/v1/estimate", json=known)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["solver"]["method"] == "known"
    assert [f["s_mm"] for f in out["forces"]] == pytest.approx([f["s_mm"] for f in
                                                                truth["forces"]], abs=0.01)
    for got, true in zip(out["forces"], truth["forces"], strict=True):
        true_mag = float(np.linalg.norm(true["force_mN"]))
        assert abs(got["magnitude_mN"] - true_mag) < 0.1 * true_mag
        assert np.sign(got["normal_mN"]) == np.sign(true["normal_mN"])
    # 0.1 mm noise per coordinate: the fit leaves about that much.
    assert 0.05 < out["fit"]["rms_residual_mm"] < 0.3


def test_estimate_unknown_positions_finds_both_contacts(client, unknown, truth):
    r = client.post("/v1/estimate", json=unknown)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["solver"]["method"] in ("global", "convex", "paper")
    got = sorted(f["s_mm"] for f in out["forces"])
    want = sorted(f["s_mm"] for f in truth["forces"])
    assert len(got) == len(want)
    assert np.max(np.abs(np.subtract(got, want))) < 5.0


def test_pixels_and_reversed_order_give_the_same_forces(client, known):
    ref = client.post("/v1/estimate", json=known).json()
    px = copy.deepcopy(known)
    spacing = 0.25
    px["centerline"] = {
        "points": [[x / spacing, y / spacing] for x, y in known["centerline"]["points"][::-1]],
        "order": "base_to_tip", "units": "px", "pixel_spacing_mm": spacing,
    }
    r = client.post("/v1/estimate", json=px)
    assert r.status_code == 200, r.text
    np.testing.assert_allclose(_forces(r.json()), _forces(ref), rtol=1e-6, atol=1e-6)


def test_example_route_returns_the_committed_example(client, known):
    r = client.get("/v1/example")
    assert r.status_code == 200
    assert r.json() == known
    # ... and it runs as the banner's curl line does: GET it, POST it back.
    r2 = client.post("/v1/estimate", content=r.content,
                     headers={"Content-Type": "application/json"})
    assert r2.status_code == 200 and len(r2.json()["forces"]) == 2


def test_time_limit_is_capped_by_the_server(client, known):
    known["time_limit_ms"] = 1e9
    r = client.post("/v1/estimate", json=known)
    assert r.status_code == 200
    assert any(w.startswith("time_limit_ms: capped") for w in r.json()["warnings"])


def test_simulate_matches_the_simulator_called_directly(client):
    spec = {"rod": {"length_mm": 150.0, "bending_stiffness_Nmm2": [[0, 120], [30, 600]]},
            "loads": [{"s_mm": 20.0, "normal_mN": 60.0, "tangential_mN": 5.0},
                      {"s_mm": 90.0, "kind": "dead", "force_mN": [0.0, -40.0]}],
            "n_nodes": 101}
    r = client.post("/v1/simulate", json=spec)
    assert r.status_code == 200, r.text
    direct = simulate_from_dict(spec).to_dict()
    out = r.json()
    assert out["converged"] is True
    np.testing.assert_allclose(out["points_mm"], direct["points_mm"], atol=1e-9)
    assert [f["s_mm"] for f in out["forces"]] == [20.0, 90.0]


def test_simulate_that_does_not_converge_says_so(client):
    spec = {"rod": {"length_mm": 200.0, "bending_stiffness_Nmm2": 0.001},
            "loads": [{"s_mm": 30.0, "normal_mN": 1e5}], "n_nodes": 11}
    r = client.post("/v1/simulate", json=spec)
    assert r.status_code == 200
    assert r.json()["converged"] is False and r.json()["load_factor"] < 1


def test_simulate_is_stopped_at_its_time_limit(client):
    # A 3 m rod with ten loads takes the simulator well over a minute.
    spec = {"rod": {"length_mm": 3000.0},
            "loads": [{"s_mm": 30.0 + 250 * i, "normal_mN": 100.0 * (-1) ** i}
                      for i in range(10)],
            "time_limit_ms": 400}
    r = client.post("/v1/simulate", json=spec)
    assert r.status_code == 422
    assert r.json()["errors"][0]["field"] == "time_limit_ms"
    assert r.elapsed.total_seconds() < 30  # stopped at the limit, not after a minute


def test_health_ready_and_index(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz").json()
    assert ready["status"] == "ready" and "known" in ready["methods"]
    assert client.get("/").json()["docs"] == "/docs"


def test_openapi_documents_every_route_and_schema(client):
    spec = client.get("/openapi.json").json()
    for path in ("/v1/estimate", "/v1/estimate/batch", "/v1/simulate", "/v1/example",
                 "/healthz", "/readyz", "/metrics"):
        assert path in spec["paths"], path
    schemas = spec["components"]["schemas"]
    for name in ("EstimateRequest", "EstimateResponse", "BatchRequest", "BatchResponse",
                 "SimulateRequest", "SimulateResponse", "SlicerMarkups", "ErrorResponse"):
        assert name in schemas, name
    assert any(s.get("name") == "X-API-Key"
               for s in spec["components"]["securitySchemes"].values())
    assert "422" in spec["paths"]["/v1/estimate"]["post"]["responses"]
    docs = client.get("/docs")
    assert docs.status_code == 200 and "swagger" in docs.text.lower()


def test_unknown_route_and_method_are_json_errors(client):
    r = client.get("/v2/nothing")
    assert r.status_code == 404 and r.json()["error"] == "not_found"
    r = client.get("/v1/estimate")
    assert r.status_code == 405 and r.json()["error"] == "method_not_allowed"


def _samples(text: str) -> dict:
    out = {}
    for fam in text_string_to_metric_families(text):
        for s in fam.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def test_metrics_count_requests_latency_solver_time_and_rejections(client, known):
    before = _samples(client.get("/metrics").text)
    assert client.post("/v1/estimate", json=known).status_code == 200
    assert client.post("/v1/estimate", json={"centerline": {}}).status_code == 422
    after = _samples(client.get("/metrics").text)

    def delta(name, **labels):
        key = (name, tuple(sorted(labels.items())))
        return after.get(key, 0.0) - before.get(key, 0.0)

    assert delta("rodforce_http_requests_total", route="/v1/estimate", method="POST",
                 status="200") == 1
    assert delta("rodforce_http_requests_total", route="/v1/estimate", method="POST",
                 status="422") == 1
    assert delta("rodforce_http_request_duration_seconds_count", route="/v1/estimate") == 2
    assert delta("rodforce_solver_duration_seconds_count", kind="estimate", method="known") == 1
    assert delta("rodforce_rejections_total", reason="invalid") == 1
    assert ("rodforce_solves_running", ()) in after and ("rodforce_ready", ()) in after
    assert after[("rodforce_ready", ())] == 1


class _Capture(logging.Handler):
    def __init__(self):
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def emit(self, record):
        self.records.append(record)


def test_request_log_line_has_ids_and_timings_but_no_coordinates(client, known):
    cap = _Capture()
    log = logging.getLogger(LOGGER_NAME)
    log.addHandler(cap)
    try:
        r = client.post("/v1/estimate", json=known, headers={"X-Request-ID": "frame-0042"})
        bad = copy.deepcopy(known)
        bad["centerline"]["points"][7][0] = float("nan")
        client.post("/v1/estimate", content=json.dumps(bad),
                    headers={"Content-Type": "application/json"})
    finally:
        log.removeHandler(cap)
    assert r.headers["x-request-id"] == "frame-0042"
    lines = [json.loads(JsonFormatter().format(rec)) for rec in cap.records
             if rec.getMessage() == "request"]
    ok = next(line for line in lines if line["request_id"] == "frame-0042")
    assert ok["method"] == "POST" and ok["path"] == "/v1/estimate" and ok["status"] == 200
    assert ok["nodes"] == len(known["centerline"]["points"])
    assert ok["duration_ms"] > 0 and ok["solve_ms"] > 0 and "queue_ms" in ok
    failed = next(line for line in lines if line["status"] == 422)
    assert failed["error_fields"] == ["centerline.points[7][0]"]
    text = "\n".join(JsonFormatter().format(rec) for rec in cap.records)
    for x, y in known["centerline"]["points"][:50]:
        assert json.dumps(x) not in text and json.dumps(y) not in text


def test_openapi_version_is_the_package_version(client):
    from importlib.metadata import version

    assert client.get("/openapi.json").json()["info"]["version"] == version("rodforce")
