"""Bad-input catalogue: every kind gets the expected 4xx naming the field, never a 5xx."""

from __future__ import annotations

import copy
import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.helpers import fields_of


def _set(body: dict, path: str, value) -> dict:
    node = body
    *parents, last = path.split(".")
    for key in parents:
        node = node.setdefault(key, {})
    node[last] = value
    return body


def _pts(body: dict) -> list:
    return body["centerline"]["points"]


def _curve(**markup) -> dict:
    cps = [{"id": str(i), "position": [float(i), 0.1 * i * i, 0.0], "positionStatus": "defined"}
           for i in range(20)]
    return {"markups": [{"type": "Curve", "controlPoints": cps, **markup}]}


def _slicer(markups: dict) -> dict:
    return {"slicer_markups": markups}


RAW = "raw"  # marker: the case is raw bytes (+ content type), not a mutation

# (id, mutation of the known example | (RAW, bytes, content-type), expected field substring)
CATALOGUE = [
    ("malformed_json", (RAW, b'{"centerline": ', "application/json"), "body"),
    ("trailing_comma", (RAW, b'{"centerline": {"points": [[0, 0],]}}', "application/json"),
     "body"),
    ("not_an_object", (RAW, b"[1, 2, 3]", "application/json"), "body"),
    ("empty_body", (RAW, b"", "application/json"), "body"),
    ("form_content_type", (RAW, b'{"a": 1}', "application/x-www-form-urlencoded"), "body"),
    ("nan_token", (RAW, None, "nan"), "centerline.points"),
    ("infinity_token", (RAW, None, "inf"), "centerline.points"),
    ("overflow_1e999", (RAW, None, "1e999"), "centerline.points"),
    ("string_coordinate", lambda b: _pts(b)[0].__setitem__(0, "abc"), "centerline.points[0][0]"),
    ("four_coordinates", lambda b: _set(b, "centerline.points", [p + [0, 0] for p in _pts(b)]),
     "centerline.points"),
    ("mixed_dimensions", lambda b: _pts(b)[5].append(1.0), "centerline.points"),
    ("one_coordinate", lambda b: _set(b, "centerline.points", [p[:1] for p in _pts(b)]),
     "centerline.points"),
    ("too_few_points", lambda b: _set(b, "centerline.points", _pts(b)[:5]), "centerline.points"),
    ("duplicate_points", lambda b: _set(b, "centerline.points", [[1.0, 2.0]] * 40),
     "centerline.points"),
    ("empty_points", lambda b: _set(b, "centerline.points", []), "centerline.points"),
    ("points_not_nested", lambda b: _set(b, "centerline.points", [1.0, 2.0, 3.0]),
     "centerline.points[0]"),
    ("coordinate_out_of_range", lambda b: _pts(b)[3].__setitem__(1, 1e9),
     "centerline.points[3][1]"),
    ("error_model_unknown_kernel",
     lambda b: _set(b, "centerline.error_model", {"kernel": "cauchy", "white_mm": 0.1}),
     "centerline.error_model.kernel"),
    ("error_model_without_length",
     lambda b: _set(b, "centerline.error_model", {"kernel": "matern52", "white_mm": 0.02,
                                                  "correlated_mm": 0.1}),
     "centerline.error_model.correlation_length_mm"),
    ("error_model_without_white",
     lambda b: _set(b, "centerline.error_model", {"kernel": "squared_exponential"}),
     "centerline.error_model.white_mm"),
    ("error_model_negative_rms",
     lambda b: _set(b, "centerline.error_model", {"kernel": "white", "white_mm": -0.1}),
     "centerline.error_model.white_mm"),
    ("missing_centerline", lambda b: b.pop("centerline"), "centerline"),
    ("centerline_not_object", lambda b: _set(b, "centerline", [1, 2]), "centerline"),
    ("points_and_slicer", lambda b: _set(b, "centerline.slicer_markups", _curve()), "centerline"),
    ("zero_stiffness", lambda b: _set(b, "instrument.bending_stiffness_Nmm2", 0),
     "instrument.bending_stiffness_Nmm2"),
    ("negative_stiffness", lambda b: _set(b, "instrument.bending_stiffness_Nmm2", -5.0),
     "instrument.bending_stiffness_Nmm2"),
    ("absurd_stiffness", lambda b: _set(b, "instrument.bending_stiffness_Nmm2", 1e12),
     "instrument.bending_stiffness_Nmm2"),
    ("negative_ei_in_table",
     lambda b: _set(b, "instrument.bending_stiffness_Nmm2", [[0, 600], [100, -1]]),
     "instrument.bending_stiffness_Nmm2"),
    ("unsorted_table",
     lambda b: _set(b, "instrument.bending_stiffness_Nmm2", [[100, 600], [0, 300]]),
     "instrument.bending_stiffness_Nmm2"),
    ("table_row_of_three", lambda b: _set(b, "instrument.bending_stiffness_Nmm2", [[0, 600, 1]]),
     "instrument.bending_stiffness_Nmm2"),
    ("rest_shape_wrong_dims",
     lambda b: _set(b, "instrument.rest_shape", {"points": [[0, 0, 0], [1, 0, 0], [2, 0, 0]]}),
     "instrument.rest_shape.points"),
    ("known_position_beyond_tip_to_base",
     lambda b: _set(b, "contacts.known_positions_mm", [500.0]), "contacts.known_positions_mm"),
    ("negative_known_position", lambda b: _set(b, "contacts.known_positions_mm", [-5.0]),
     "contacts.known_positions_mm"),
    ("duplicate_known_positions", lambda b: _set(b, "contacts.known_positions_mm", [40.0, 40.0]),
     "contacts.known_positions_mm"),
    ("too_many_known_positions",
     lambda b: _set(b, "contacts.known_positions_mm", [10.0 * k for k in range(1, 9)]),
     "contacts.known_positions_mm"),
    ("known_method_without_positions", lambda b: _set(b, "contacts", {}),
     "contacts.known_positions_mm"),
    ("min_forces_above_max", lambda b: _set(b, "contacts", {"min_forces": 3, "max_forces": 1}),
     "contacts"),
    ("max_forces_too_many", lambda b: _set(b, "contacts", {"max_forces": 9}),
     "contacts.max_forces"),
    ("search_range_reversed",
     lambda b: b.update(method="auto", contacts={"search_range_mm": [100.0, 10.0]}),
     "contacts.search_range_mm"),
    ("search_range_beyond_instrument",
     lambda b: b.update(method="auto", contacts={"search_range_mm": [500.0, 600.0]}),
     "contacts.search_range_mm"),
    ("grid_spacing_zero", lambda b: b.update(method="auto", contacts={"grid_spacing_mm": 0}),
     "contacts.grid_spacing_mm"),
    ("too_many_grid_candidates",
     lambda b: b.update(method="auto", contacts={"grid_spacing_mm": 0.001}),
     "contacts.grid_spacing_mm"),
    ("unknown_method", lambda b: _set(b, "method", "magic"), "method"),
    ("unknown_units", lambda b: _set(b, "centerline.units", "inch"), "centerline.units"),
    ("unknown_order", lambda b: _set(b, "centerline.order", "sideways"), "centerline.order"),
    ("unknown_sliding", lambda b: _set(b, "friction.sliding", "backwards"), "friction.sliding"),
    ("unknown_anchor_mode", lambda b: _set(b, "anchor.mode", "glued"), "anchor.mode"),
    ("unknown_smoothing", lambda b: _set(b, "smoothing", {"method": "gauss"}), "smoothing.method"),
    ("negative_friction", lambda b: _set(b, "friction.coefficient", -0.1),
     "friction.coefficient"),
    ("px_without_spacing", lambda b: _set(b, "centerline.units", "px"),
     "centerline.pixel_spacing_mm"),
    ("negative_pixel_spacing", lambda b: b["centerline"].update(units="px", pixel_spacing_mm=-1),
     "centerline.pixel_spacing_mm"),
    ("known_anchor_without_position", lambda b: _set(b, "anchor", {"mode": "known"}), "anchor"),
    ("known_anchor_wrong_dims",
     lambda b: _set(b, "anchor", {"mode": "known", "position_mm": [0, 0, 0],
                                  "tangent": [1, 0, 0]}), "anchor"),
    ("known_anchor_zero_tangent",
     lambda b: _set(b, "anchor", {"mode": "known", "position_mm": [0, 0], "tangent": [0, 0]}),
     "anchor.tangent"),
    ("unknown_top_level_field", lambda b: _set(b, "colour", "blue"), "colour"),
    ("negative_time_limit", lambda b: _set(b, "time_limit_ms", -1), "time_limit_ms"),
    ("slicer_without_curve",
     lambda b: _set(b, "centerline", _slicer({"markups": [{"type": "Fiducial"}]})),
     "centerline.slicer_markups.markups"),
    ("slicer_unknown_coordinate_system",
     lambda b: _set(b, "centerline", _slicer(_curve(coordinateSystem="XYZ"))),
     "coordinateSystem"),
    ("slicer_unknown_units",
     lambda b: _set(b, "centerline", _slicer(_curve(coordinateUnits="cm"))), "coordinateUnits"),
    ("slicer_2d_position",
     lambda b: (b.update(centerline=_slicer(_curve())),
                b["centerline"]["slicer_markups"]["markups"][0]["controlPoints"][4].update(
                    position=[1.0, 2.0])), "controlPoints[4].position"),
    ("slicer_with_px_units",
     lambda b: _set(b, "centerline", {**_slicer(_curve()), "units": "px",
                                      "pixel_spacing_mm": 0.2}), "centerline.units"),
    ("slicer_markups_missing_list", lambda b: _set(b, "centerline", _slicer({"x": 1})),
     "centerline.slicer_markups.markups"),
]


def _request(case, known: dict) -> tuple[bytes, str]:
    if isinstance(case, tuple) and case[0] == RAW:
        _, raw, kind = case
        if raw is None:  # a non-finite number token in the points
            text = json.dumps(known)
            first = json.dumps(known["centerline"]["points"][0][1])
            token = {"nan": "NaN", "inf": "Infinity", "1e999": "1e999"}[kind]
            return text.replace(first, token, 1).encode(), "application/json"
        return raw, kind
    body = copy.deepcopy(known)
    case(body)
    return json.dumps(body).encode(), "application/json"


def test_catalogue_is_large_enough():
    assert len(CATALOGUE) >= 30
    assert len({c[0] for c in CATALOGUE}) == len(CATALOGUE)


@pytest.mark.parametrize(("name", "case", "field"), CATALOGUE, ids=[c[0] for c in CATALOGUE])
def test_bad_input_is_422_naming_the_field(client, known, name, case, field):
    content, ctype = _request(case, known)
    r = client.post("/v1/estimate", content=content, headers={"Content-Type": ctype})
    assert r.status_code == 422, (name, r.status_code, r.text[:300])
    reply = r.json()
    assert reply["error"] == "invalid_request"
    assert any(field in f for f in fields_of(reply)), (field, reply)
    assert field.split("[")[0] in reply["message"], reply["message"]
    assert reply["request_id"] == r.headers["x-request-id"]


def test_too_many_nodes_is_422(known):
    from tests.helpers import running_app

    with running_app(workers=1, max_nodes=100) as c:
        r = c.post("/v1/estimate", json=known)
    assert r.status_code == 422
    assert fields_of(r.json()) == ["centerline.points"]
    assert "RODFORCE_MAX_NODES" in r.json()["message"]


def test_unavailable_method_is_422_naming_method(client, unknown, monkeypatch):
    from rodforce.solver.methods import estimate as est

    est.load_methods()
    monkeypatch.delitem(est.METHODS, "convex")
    unknown["method"] = "convex"
    r = client.post("/v1/estimate", json=unknown)
    assert r.status_code == 422
    assert fields_of(r.json()) == ["method"]
    assert "not available" in r.json()["message"]


SIM_OK = {"rod": {"length_mm": 200.0, "bending_stiffness_Nmm2": 300.0},
          "loads": [{"s_mm": 30.0, "normal_mN": 50.0}], "n_nodes": 21}

SIM_CATALOGUE = [
    ("negative_length", lambda b: _set(b, "rod.length_mm", -1), "rod.length_mm"),
    ("too_long", lambda b: _set(b, "rod.length_mm", 1e6), "rod.length_mm"),
    ("zero_stiffness", lambda b: _set(b, "rod.bending_stiffness_Nmm2", 0), "rod"),
    ("unsorted_table", lambda b: _set(b, "rod.bending_stiffness_Nmm2", [[100, 300], [0, 300]]),
     "rod.bending_stiffness_Nmm2"),
    ("load_beyond_rod", lambda b: b["loads"][0].update(s_mm=250.0), "loads[0].s_mm"),
    ("negative_load_position", lambda b: b["loads"][0].update(s_mm=-1.0), "loads[0].s_mm"),
    ("unknown_kind", lambda b: b["loads"][0].update(kind="magnetic"), "loads[0].kind"),
    ("dead_without_vector", lambda b: b["loads"][0].update(kind="dead"), "loads[0]"),
    ("normal_direction_in_2d", lambda b: b["loads"][0].update(normal_direction=[0, 0, 1]),
     "loads[0].normal_direction"),
    ("huge_load", lambda b: b["loads"][0].update(normal_mN=1e9), "loads[0].normal_mN"),
    ("one_node", lambda b: _set(b, "n_nodes", 1), "n_nodes"),
    ("too_many_nodes", lambda b: _set(b, "n_nodes", 10**6), "n_nodes"),
    ("zero_tol", lambda b: _set(b, "tol", 0), "tol"),
    ("unknown_field", lambda b: _set(b, "gravity", 9.81), "gravity"),
    ("too_many_loads",
     lambda b: _set(b, "loads", [{"s_mm": float(i), "normal_mN": 1.0} for i in range(50)]),
     "loads"),
    ("wrong_base_dims", lambda b: _set(b, "rod.base_tangent", [1, 0, 0, 0]), "rod"),
]


@pytest.mark.parametrize(("name", "mutate", "field"), SIM_CATALOGUE,
                         ids=[c[0] for c in SIM_CATALOGUE])
def test_bad_simulate_input_is_422(client, name, mutate, field):
    body = copy.deepcopy(SIM_OK)
    mutate(body)
    r = client.post("/v1/simulate", json=body)
    assert r.status_code == 422, (name, r.text[:300])
    assert any(f.startswith(field) or field in f for f in fields_of(r.json())), r.json()


# Random damage to a valid request: whatever it is, the reply is never a 5xx.
_values = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5),
    st.lists(st.floats(-1e3, 1e3), max_size=4), st.just([]), st.just({}),
)
_paths = st.sampled_from([
    "centerline.points", "centerline.order", "centerline.units", "centerline.pixel_spacing_mm",
    "instrument.bending_stiffness_Nmm2", "instrument.rest_shape", "anchor.mode",
    "anchor.position_mm", "anchor.tangent", "anchor.at", "contacts.known_positions_mm",
    "contacts.max_forces", "contacts.min_spacing_mm", "contacts.search_range_mm",
    "friction.coefficient", "friction.sliding", "smoothing.window_mm", "smoothing.polyorder",
    "method", "solver", "time_limit_ms",
])


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(damage=st.lists(st.tuples(_paths, _values), min_size=1, max_size=3))
def test_fuzzed_requests_never_5xx(client, known, damage):
    body = copy.deepcopy(known)
    body["centerline"]["points"] = body["centerline"]["points"][::4]  # keep each solve quick
    body["contacts"]["known_positions_mm"] = [40.0]
    for path, value in damage:
        _set(body, path, value)
    r = client.post("/v1/estimate", content=json.dumps(body, allow_nan=True),
                    headers={"Content-Type": "application/json"})
    assert r.status_code < 500, (damage, r.text[:300])
    if r.status_code != 200:
        assert r.json()["message"]
