"""Every limit of the table in docs/reliability.md is enforced.

The table is read from the document: each row must have a check here and each check
a row, with the same default and setting, so the documentation cannot drift from the
code. Limits with a setting are tested at a small value set on the app (the request
at the limit passes, one above it is refused naming the setting) and their documented
default is compared with ``Settings()``.
"""

from __future__ import annotations

import copy
import json
import re
import threading

import numpy as np
import pytest

from rodforce.app import schemas
from rodforce.app.settings import Settings
from tests.helpers import EXAMPLES, REPO, fields_of, running_app

DOC = REPO / "docs" / "reliability.md"
KNOWN = json.loads((EXAMPLES / "frame_known.json").read_text())
UNKNOWN = json.loads((EXAMPLES / "frame_unknown.json").read_text())
SMALL = {"max_nodes": 300, "max_grid_candidates": 100, "max_batch_frames": 2, "max_loads": 2,
         "max_body_mb": 0.2, "max_time_limit_ms": 800.0, "workers": 1, "queue_size": 1}


def limits_table() -> dict[str, tuple[str, str]]:
    """{limit: (default, setting)} from the limits table of docs/reliability.md."""
    text = DOC.read_text()
    block = text.split("<!-- limits-table: begin -->")[1].split("<!-- limits-table: end -->")[0]
    rows = [ln for ln in block.strip().splitlines()[2:] if ln.startswith("|")]
    out = {}
    for row in rows:
        name, default, setting, _ = (c.strip() for c in row.strip("|").split("|", 3))
        out[name] = (default, setting.replace("`", ""))
    return out


@pytest.fixture(scope="module")
def app():
    with running_app(**SMALL) as c:
        yield c


def resampled(n: int, body=KNOWN) -> dict:
    """``body`` with its centerline resampled to ``n`` points (same shape)."""
    b = copy.deepcopy(body)
    p = np.asarray(b["centerline"]["points"])
    t, u = np.linspace(0, 1, len(p)), np.linspace(0, 1, n)
    b["centerline"]["points"] = np.c_[np.interp(u, t, p[:, 0]), np.interp(u, t, p[:, 1])].tolist()
    return b


def refused(r, field: str, setting: str | None = None, status: int = 422) -> None:
    assert r.status_code == status, r.text[:300]
    assert any(f.startswith(field) for f in fields_of(r.json())), r.json()
    if setting:
        assert setting in r.json()["message"], r.json()["message"]


# -- limits with a setting ----------------------------------------------------------------
def check_body(app):
    limit = int(SMALL["max_body_mb"] * 1024 * 1024)
    small = resampled(300)
    small["centerline"]["points"] = [[round(x, 2) for x in p] for p in
                                     small["centerline"]["points"]]
    data = json.dumps(small).encode()
    padded = data[:-1] + b" " * (limit - len(data)) + b"}"  # exactly at the limit
    assert len(padded) == limit
    ok = app.post("/v1/estimate", content=padded, headers={"Content-Type": "application/json"})
    assert ok.status_code == 200, ok.text[:300]
    r = app.post("/v1/estimate", content=padded + b" ",
                 headers={"Content-Type": "application/json"})
    refused(r, "body", "RODFORCE_MAX_BODY_MB", status=413)


def check_points(app):
    assert app.post("/v1/estimate", json=resampled(300)).status_code == 200
    refused(app.post("/v1/estimate", json=resampled(301)), "centerline.points",
            "RODFORCE_MAX_NODES")


def check_sim_nodes(app):
    spec = {"loads": [{"s_mm": 20, "normal_mN": 30}], "n_nodes": 300}
    assert app.post("/v1/simulate", json=spec).status_code == 200
    refused(app.post("/v1/simulate", json={**spec, "n_nodes": 301}), "n_nodes",
            "RODFORCE_MAX_NODES")


def check_grid(app):
    body = resampled(300, UNKNOWN)
    body["method"] = "convex"
    body["contacts"] = {**body["contacts"], "search_range_mm": [0.0, 99.0],
                        "grid_spacing_mm": 1.0}  # 100 candidates
    assert app.post("/v1/estimate", json=body).status_code == 200
    body["contacts"]["search_range_mm"] = [0.0, 100.0]  # 101
    refused(app.post("/v1/estimate", json=body), "contacts.grid_spacing_mm",
            "RODFORCE_MAX_GRID_CANDIDATES")


def check_batch(app):
    small = resampled(200)
    frames = [{"centerline": small["centerline"]}] * 2
    body = {"frames": frames, "contacts": small["contacts"], "method": "known",
            "instrument": small["instrument"]}
    assert app.post("/v1/estimate/batch", json=body).json()["succeeded"] == 2
    refused(app.post("/v1/estimate/batch", json={**body, "frames": frames * 2}), "frames",
            "RODFORCE_MAX_BATCH_FRAMES")


def check_loads(app):
    loads = [{"s_mm": 20, "normal_mN": 30}, {"s_mm": 80, "normal_mN": -20}]
    spec = {"loads": loads, "n_nodes": 21}
    r = app.post("/v1/simulate", json=spec)
    # within the limit; on a loaded machine the child may miss the 800 ms cap, which is
    # another limit (time_limit_ms), not this one
    assert r.status_code == 200 or fields_of(r.json()) == ["time_limit_ms"], r.json()
    refused(app.post("/v1/simulate", json={**spec, "loads": loads + [loads[0]]}), "loads",
            "RODFORCE_MAX_LOADS")


def check_frame_time(app):
    svc = app.app.state.service
    seen: list[float] = []
    real = svc.estimate_fn
    svc.estimate_fn = lambda p: seen.append(p.time_limit_ms) or real(p)
    try:
        r = app.post("/v1/estimate", json={**resampled(200), "time_limit_ms": 5000.0})
        default = app.post("/v1/estimate", json=resampled(200))
    finally:
        svc.estimate_fn = real
    assert r.status_code == 200 and default.status_code == 200
    assert any(w.startswith("time_limit_ms: capped at 800 ms") for w in r.json()["warnings"])
    assert seen == [SMALL["max_time_limit_ms"]] * 2  # the cap, and the default


def check_sim_time(app):
    spec = {"rod": {"length_mm": 400.0}, "n_nodes": 50, "time_limit_ms": 5000.0,
            "loads": [{"s_mm": 10.0 * k, "normal_mN": 900.0 * (-1) ** k} for k in (1, 2)]}
    r = app.post("/v1/simulate", json={**spec, "time_limit_ms": 1.0})
    refused(r, "time_limit_ms")
    assert "1 ms" in r.json()["message"]


def check_queue(app):
    svc, gate = app.app.state.service, threading.Event()
    blockers = [svc.pool.submit(gate.wait, 30) for _ in range(2)]  # 1 worker + 1 queued
    try:
        r = app.post("/v1/estimate", json=resampled(200))
        assert r.status_code == 503 and r.json()["error"] == "overloaded"
        assert r.headers["retry-after"] == str(Settings().retry_after_s)
    finally:
        gate.set()
        for b in blockers:
            b.result(timeout=10)


# -- fixed limits -------------------------------------------------------------------------
def _bad(app, mutate, field):
    body = resampled(200)
    mutate(body)
    refused(app.post("/v1/estimate", json=body), field)


def check_forces(app):
    body = resampled(200, UNKNOWN)
    body["contacts"]["max_forces"] = schemas.Contacts.model_fields["max_forces"].metadata[1].le
    assert body["contacts"]["max_forces"] == 3
    body["contacts"]["max_forces"] += 1
    refused(app.post("/v1/estimate", json=body), "contacts.max_forces")


def check_known_positions(app):
    assert schemas.MAX_KNOWN_CONTACTS == 6
    _bad(app, lambda b: b["contacts"].update(known_positions_mm=[10.0 + 15 * k for k in
                                                                range(7)]),
         "contacts.known_positions_mm")


def check_coordinates(app):
    assert schemas.COORD_LIMIT == 1e6
    _bad(app, lambda b: b["centerline"]["points"][3].__setitem__(1, 1.0e6 + 1),
         "centerline.points[3][1]")
    _bad(app, lambda b: b["centerline"].update(units="px", pixel_spacing_mm=100.0,
                                               points=(np.asarray(b["centerline"]["points"])
                                                       * 100).tolist()),
         "centerline.points")


def check_length(app):
    assert schemas.MIN_LENGTH_MM == 1.0
    _bad(app, lambda b: b["centerline"].update(points=(np.asarray(b["centerline"]["points"])
                                                       * 1e-3).tolist()), "centerline.points")


def check_distinct(app):
    _bad(app, lambda b: b["centerline"].update(
        points=[p for p in b["centerline"]["points"][:7] for _ in range(5)]),
         "centerline.points")


def check_ei(app):
    lo, hi = schemas.EI_RANGE
    assert (lo, hi) == (1e-3, 1e7)
    for v in (lo / 2, hi * 2):
        _bad(app, lambda b, v=v: b.update(instrument={"bending_stiffness_Nmm2": v}),
             "instrument.bending_stiffness_Nmm2")


def check_friction(app):
    _bad(app, lambda b: b.update(friction={"coefficient": 2.01}), "friction.coefficient")


def check_window(app):
    _bad(app, lambda b: b.update(smoothing={"window_mm": 100.5}), "smoothing.window_mm")


def check_rod_length(app):
    r = app.post("/v1/simulate", json={"rod": {"length_mm": 5000.5}, "n_nodes": 11})
    refused(r, "rod.length_mm")


def check_sim_load(app):
    r = app.post("/v1/simulate", json={"loads": [{"s_mm": 20, "normal_mN": 1.0e5 + 1}],
                                       "n_nodes": 11})
    refused(r, "loads[0].normal_mN")


CHECKS = {
    "request body": ("5 MB", "RODFORCE_MAX_BODY_MB", check_body),
    "centerline points per frame": ("4000", "RODFORCE_MAX_NODES", check_points),
    "simulation output nodes": ("4000", "RODFORCE_MAX_NODES", check_sim_nodes),
    "contact grid candidates per frame": ("1000", "RODFORCE_MAX_GRID_CANDIDATES", check_grid),
    "forces searched per frame": ("3", "–", check_forces),
    "known contact positions": ("6", "–", check_known_positions),
    "frames per batch": ("500", "RODFORCE_MAX_BATCH_FRAMES", check_batch),
    "loads per simulation": ("10", "RODFORCE_MAX_LOADS", check_loads),
    "time per frame": ("5000 ms", "RODFORCE_MAX_TIME_LIMIT_MS", check_frame_time),
    "time per simulation": ("5000 ms", "RODFORCE_MAX_TIME_LIMIT_MS", check_sim_time),
    "solves running or waiting": ("workers + 2 × workers",
                                  "RODFORCE_WORKERS, RODFORCE_QUEUE_SIZE", check_queue),
    "coordinates": ("±1e6 mm", "–", check_coordinates),
    "centerline length": ("at least 1 mm", "–", check_length),
    "distinct points": ("at least 8", "–", check_distinct),
    "bending stiffness EI": ("1e-3 to 1e7 N·mm²", "–", check_ei),
    "friction coefficient": ("0 to 2", "–", check_friction),
    "smoothing window": ("0 to 100 mm", "–", check_window),
    "simulated rod length": ("5000 mm", "–", check_rod_length),
    "simulated load": ("±1e5 mN per component", "–", check_sim_load),
}
DEFAULTS = {"RODFORCE_MAX_BODY_MB": ("max_body_mb", 5.0), "RODFORCE_MAX_NODES": ("max_nodes", 4000),
            "RODFORCE_MAX_GRID_CANDIDATES": ("max_grid_candidates", 1000),
            "RODFORCE_MAX_BATCH_FRAMES": ("max_batch_frames", 500),
            "RODFORCE_MAX_LOADS": ("max_loads", 10),
            "RODFORCE_MAX_TIME_LIMIT_MS": ("max_time_limit_ms", 5000.0)}


def test_the_table_and_the_checks_agree():
    table = limits_table()
    assert set(table) == set(CHECKS)
    for name, (default, setting, _) in CHECKS.items():
        assert table[name] == (default, setting), name


def test_documented_defaults_are_the_settings_defaults():
    s = Settings(workers=3)
    for attr, value in DEFAULTS.values():
        assert getattr(s, attr) == value, attr
    assert s.queue_capacity == 2 * s.workers
    documented = {setting for _, setting, _ in CHECKS.values()}
    for var in DEFAULTS:
        assert var in documented
        assert re.search(rf"\b{var}\b", (REPO / "app" / "settings.py").read_text())


@pytest.mark.parametrize("name", list(CHECKS))
def test_limit_is_enforced(app, name):
    CHECKS[name][2](app)
