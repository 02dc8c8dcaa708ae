"""Property tests of the parsers and the model through the service.

Whatever the workstation sends - arbitrary point clouds, degenerate shapes (straight,
zig-zag, self-intersecting, duplicated points, huge offsets, tiny or huge scales),
extreme stiffness tables, any method - the reply is either 200 with a schema-valid,
finite body (problems flagged in ``warnings``) or a 422 that names a field. Never a
5xx, never an exception escaping, never NaN or Infinity in the JSON. And the same
request gives the same answer.

Hypothesis runs derandomized (fixed examples, no database) so CI is reproducible;
frames are at most 200 points so each solve takes milliseconds.
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from rodforce.app.schemas import EstimateRequest, EstimateResponse
from tests.helpers import EXAMPLES, running_app

pytestmark = pytest.mark.slow  # long: live servers, fuzzing, SCIP

SETTINGS = settings(max_examples=200, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])
FRAME = json.loads((EXAMPLES / "frame_known.json").read_text())
REAL = np.asarray(FRAME["centerline"]["points"])[::3]  # 178 points of a simulated frame
METHODS = ("known", "convex", "global", "paper", "auto")


@pytest.fixture(scope="module")
def client():
    with running_app(workers=1, max_time_limit_ms=3000.0) as c:
        yield c


def strict_json(text: str):
    """Parse JSON, refusing NaN and ±Infinity (which ``json.loads`` accepts)."""
    def bad(token):
        raise AssertionError(f"non-finite number {token} in a response")
    return json.loads(text, parse_constant=bad)


def _finite(obj) -> bool:
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, dict):
        return all(_finite(v) for v in obj.values())
    if isinstance(obj, list):
        return all(_finite(v) for v in obj)
    return True


def check_honest(r, body: dict) -> dict:
    """The reply to ``body`` is a valid 200 or a 422 naming a field; returns the JSON."""
    assert r.status_code in (200, 422), (r.status_code, r.text[:400])
    reply = strict_json(r.text)
    if r.status_code == 422:
        assert reply["message"] and reply["errors"], reply
        assert all(e["field"] and e["message"] for e in reply["errors"]), reply
        return reply
    EstimateResponse.model_validate(reply)
    assert _finite(reply)
    assert all(isinstance(w, str) and w for w in reply["warnings"])
    contacts = body.get("contacts", {})
    if contacts.get("known_positions_mm"):
        assert len(reply["forces"]) == len(contacts["known_positions_mm"])
    else:
        assert len(reply["forces"]) <= contacts.get("max_forces", 2), reply["forces"]
    return reply


def post(client, body: dict):
    note(json.dumps(body))  # printed with a failing example, to reproduce it by hand
    return client.post("/v1/estimate", content=json.dumps(body),
                       headers={"Content-Type": "application/json"})


# -- shapes -------------------------------------------------------------------------------
def _straight(n, dim, rng):
    d = rng.normal(size=dim)
    return np.outer(np.linspace(0.0, 200.0, n), d / np.linalg.norm(d))


def _zigzag(n, dim, rng):
    p = np.zeros((n, dim))
    p[:, 0] = np.linspace(0.0, 200.0, n)
    p[:, 1] = rng.uniform(0.01, 20.0) * (-1.0) ** np.arange(n)
    return p


def _loop(n, dim, rng):
    t = np.linspace(0.0, rng.uniform(2.0, 6.0) * np.pi, n)
    r = rng.uniform(5.0, 60.0)
    p = np.zeros((n, dim))
    p[:, 0], p[:, 1] = r * np.cos(t), r * np.sin(t) * np.cos(t)  # crosses itself
    if dim == 3:
        p[:, 2] = rng.uniform(0.0, 5.0) * t
    return p


def _duplicated(n, dim, rng):
    base = REAL[: max(n // 3, 8)]
    base = np.c_[base, np.zeros(len(base))] if dim == 3 else base
    reps = rng.integers(1, 5, size=len(base))
    return np.repeat(base, reps, axis=0)


def _doubled_back(n, dim, rng):
    base = REAL if dim == 2 else np.c_[REAL, np.zeros(len(REAL))]
    return np.r_[base, base[::-1], base][: max(n, 8)]


def _cloud(n, dim, rng):
    return rng.uniform(-100.0, 100.0, size=(n, dim))


def _real(n, dim, rng):
    base = REAL if dim == 2 else np.c_[REAL, rng.normal(0.0, 0.1, len(REAL))]
    return base + rng.normal(0.0, rng.choice([0.0, 0.1, 2.0]), base.shape)


SHAPES = {"straight": _straight, "zigzag": _zigzag, "self_intersecting": _loop,
          "duplicated": _duplicated, "doubled_back": _doubled_back, "cloud": _cloud,
          "real": _real}


@st.composite
def frames(draw) -> dict:
    """An estimate request with a drawn shape, scale, offset, stiffness and method."""
    shape = draw(st.sampled_from(sorted(SHAPES)))
    dim = draw(st.sampled_from([2, 3]))
    n = draw(st.sampled_from([0, 7, 8, 9, 20, 60, 120, 200]) | st.integers(10, 200))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    pts = SHAPES[shape](n, dim, rng) if n or shape != "cloud" else np.zeros((0, dim))
    scale = draw(st.sampled_from([1e-6, 1e-3, 0.1, 1.0, 1.0, 1.0, 1.0, 10.0, 1e3]))
    offset = draw(st.sampled_from([0.0, 0.0, -250.0, 9.0e5]))
    pts = pts * scale + offset
    body = copy.deepcopy(FRAME)
    body["centerline"] = {"points": pts.tolist(),
                          "order": draw(st.sampled_from(["tip_to_base", "base_to_tip"]))}
    body["method"] = draw(st.sampled_from(METHODS))
    # Positions and grid follow the polyline's length, so that scaled shapes are solved
    # rather than all refused for positions off the instrument or too many candidates.
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) if n > 1 else 0.0
    body["contacts"] = {"max_forces": draw(st.integers(1, 3)),
                        "grid_spacing_mm": max(1.0, length / 150.0),
                        "min_spacing_mm": max(10.0, length / 20.0)}
    fractions = st.lists(st.floats(0.0, 0.95), min_size=1, max_size=3, unique=True)
    if body["method"] == "known" or (body["method"] == "auto" and draw(st.booleans())):
        body["contacts"] = {"known_positions_mm": [0.8 * f * length for f in draw(fractions)]}
    body["instrument"] = {"bending_stiffness_Nmm2": draw(stiffness())}
    body["friction"] = {"coefficient": draw(st.sampled_from([None, 0.0, 0.3, 2.0])),
                        "sliding": draw(st.sampled_from(["unknown", "inserting", "none"]))}
    body["anchor"] = {"mode": "free", "at": draw(st.sampled_from(["base", "tip"]))}
    return body


@st.composite
def stiffness(draw):
    """A constant EI or a table: from the edges of the allowed range, with jumps."""
    ei = st.sampled_from([1e-3, 1e-2, 1.0, 600.0, 1e5, 1e7])
    if draw(st.booleans()):
        return draw(ei)
    s = sorted(draw(st.lists(st.floats(0.0, 400.0), min_size=1, max_size=40, unique=True)))
    return [[v, draw(ei)] for v in s]


@SETTINGS
@given(body=frames())
def test_any_frame_gets_a_result_or_a_named_422(client, body):
    check_honest(post(client, body), body)


@settings(SETTINGS, max_examples=25)
@given(body=frames())
def test_the_same_frame_gives_the_same_answer(client, body):
    first, second = post(client, body), post(client, body)
    a, b = check_honest(first, body), check_honest(second, body)
    if any((r.get("solver") or {}).get("status") == "time_limit" for r in (a, b)):
        # stopped by the wall clock: how far it got, and whether a solver that fails when
        # it runs to the end got that far, depends on the machine's load
        return
    assert first.status_code == second.status_code
    for reply in (a, b):
        reply.pop("request_id", None)
        if "solver" in reply:  # wall times differ from run to run
            reply["solver"].pop("time_ms")
            for key in ("time_ms", "stage_ms"):
                (reply["solver"].get("certificate") or {}).pop(key, None)
            cert = reply["solver"].get("certificate") or {}
            (cert.get("relaxation") or {}).pop("solve_ms", None)
    assert a == b


@SETTINGS
@given(table=st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0,
                               max_size=3), min_size=0, max_size=6))
def test_any_stiffness_table_is_used_or_refused_by_name(client, table):
    body = copy.deepcopy(FRAME)
    body["centerline"]["points"] = REAL.tolist()
    body["contacts"] = {"known_positions_mm": [47.6]}
    body["instrument"] = {"bending_stiffness_Nmm2": table}
    r = client.post("/v1/estimate", content=json.dumps(body, allow_nan=True),
                    headers={"Content-Type": "application/json"})
    reply = check_honest(r, body)
    if r.status_code == 422:
        assert any(e["field"].startswith("instrument.bending_stiffness_Nmm2")
                   for e in reply["errors"]), reply


# -- the parsers alone --------------------------------------------------------------------
JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-10**12, 10**12)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner,
                                                                max_size=5),
    max_leaves=25,
)
SLICER_KEYS = st.sampled_from(["position", "positionStatus", "coordinateSystem",
                               "coordinateUnits", "type", "controlPoints", "markups"])


@SETTINGS
@given(value=JSON, where=SLICER_KEYS, point=st.integers(0, 30))
def test_slicer_parser_raises_only_validation_errors(value, where, point):
    cps = [{"position": [float(x), float(y), 0.0]} for x, y in REAL[::5]]
    markup = {"type": "Curve", "coordinateSystem": "RAS", "coordinateUnits": "mm",
              "controlPoints": cps}
    doc = {"markups": [markup]}
    if where in ("position", "positionStatus"):
        cps[point % len(cps)][where] = value
    elif where == "markups":
        doc["markups"] = value
    else:
        markup[where] = value
    try:
        req = EstimateRequest.model_validate({"centerline": {"slicer_markups": doc}})
    except ValidationError as exc:
        assert exc.errors()
        return
    pts = req.centerline.points_mm()
    assert np.all(np.isfinite(pts)) and pts.shape[1] == 3


@SETTINGS
@given(value=JSON, where=st.sampled_from([
    "centerline", "centerline.points", "instrument", "anchor", "anchor.position_mm",
    "contacts", "contacts.search_range_mm", "friction", "smoothing", "method", "solver"]))
def test_request_parser_raises_only_validation_errors(value, where):
    body = copy.deepcopy(FRAME)
    node, *path = where.split(".")
    if path:
        body.setdefault(node, {})
        if isinstance(body[node], dict):
            body[node][path[0]] = value
    else:
        body[node] = value
    try:
        req = EstimateRequest.model_validate(body)
    except ValidationError as exc:
        assert exc.errors()
        return
    req.to_problem()  # a request that validates always becomes a solver problem
