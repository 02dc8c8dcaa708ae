"""Everyday mistakes get a clear 422 or an honest warning, through HTTP and the CLI alike.

Each row of the README's "Common mistakes and what rodforce says" is a case here: the
HTTP reply and ``rodforce estimate`` must say the same words.
"""

from __future__ import annotations

import copy
import json
import re

import numpy as np
import pytest

from rodforce.app.cli import main as cli
from tests.helpers import EXAMPLES, jtip_frame

KNOWN = json.loads((EXAMPLES / "frame_known.json").read_text())
UNKNOWN = json.loads((EXAMPLES / "frame_unknown.json").read_text())
TRUTH = json.loads((EXAMPLES / "truth.json").read_text())


def _cli(tmp_path, capsys, body: dict) -> tuple[int, str, dict | None]:
    path = tmp_path / "frame.json"
    path.write_text(json.dumps(body))
    code = cli(["estimate", str(path)])
    out, err = capsys.readouterr()
    return code, err, json.loads(out) if code == 0 else None


def _refused(client, tmp_path, capsys, body: dict, field: str, words: str) -> None:
    r = client.post("/v1/estimate", json=body)
    assert r.status_code == 422, r.text
    fields = [e["field"] for e in r.json()["errors"]]
    assert field in fields, r.json()
    assert re.search(words, r.json()["message"]), r.json()["message"]
    code, err, _ = _cli(tmp_path, capsys, body)
    assert code == 2
    assert r.json()["message"] in err  # the same words on both


def _warned(client, tmp_path, capsys, body: dict, words: str) -> dict:
    r = client.post("/v1/estimate", json=body)
    assert r.status_code == 200, r.text
    reply = r.json()
    hits = [w for w in reply["warnings"] if re.search(words, w)]
    assert hits, reply["warnings"]
    code, _, cli_reply = _cli(tmp_path, capsys, body)
    assert code == 0 and hits[0] in cli_reply["warnings"]
    return reply


def test_missing_stiffness_is_refused_naming_it(client, tmp_path, capsys):
    body = {k: v for k, v in KNOWN.items() if k != "instrument"}
    _refused(client, tmp_path, capsys, body, "instrument.bending_stiffness_Nmm2",
             "required: every force scales with the bending stiffness")
    body["instrument"] = {}
    _refused(client, tmp_path, capsys, body, "instrument.bending_stiffness_Nmm2", "required")


def test_points_sent_base_to_tip_are_turned_round(client, tmp_path, capsys):
    body = copy.deepcopy(KNOWN)
    body["centerline"]["points"] = body["centerline"]["points"][::-1]
    body["centerline"].pop("order", None)
    reply = _warned(client, tmp_path, capsys, body, r"^centerline\.order: the points were read "
                    "base to tip")
    assert reply["fit"]["point_order"] == "base_to_tip"
    assert reply["fit"]["point_order_source"] == "data"
    right = client.post("/v1/estimate", json=KNOWN).json()
    np.testing.assert_allclose([f["magnitude_mN"] for f in reply["forces"]],
                               [f["magnitude_mN"] for f in right["forces"]], rtol=1e-6)


def test_an_explicit_order_is_obeyed_with_a_warning_when_it_looks_wrong(client, tmp_path,
                                                                        capsys):
    body = copy.deepcopy(KNOWN)
    body["centerline"]["points"] = body["centerline"]["points"][::-1]
    body["centerline"]["order"] = "tip_to_base"  # wrong: the first point is the base
    reply = _warned(client, tmp_path, capsys, body, r"as requested, but the known positions "
                    r"fit [\d.]+ times better")
    assert reply["fit"]["point_order"] == "tip_to_base"
    assert reply["fit"]["point_order_source"] == "request"


def test_the_right_order_gets_no_order_warning(client):
    for body in (KNOWN, {**KNOWN, "centerline": {**KNOWN["centerline"], "order": "auto"}}):
        reply = client.post("/v1/estimate", json=body).json()
        assert not [w for w in reply["warnings"] if w.startswith("centerline.order")]
        assert reply["fit"]["point_order"] == "tip_to_base"


def test_pixels_sent_as_mm(client, tmp_path, capsys):
    px = copy.deepcopy(KNOWN)
    px["centerline"]["points"] = (np.asarray(KNOWN["centerline"]["points"]) / 0.25).tolist()
    _warned(client, tmp_path, capsys, px, r"^centerline\.units: the centerline is \d+ mm long")
    px["instrument"]["length_mm"] = 300.0
    _refused(client, tmp_path, capsys, px, "centerline.points",
             r"longer than the instrument \(instrument\.length_mm 300\)")
    whole = copy.deepcopy(KNOWN)
    whole["centerline"]["points"] = np.round(np.asarray(KNOWN["centerline"]["points"]) / 0.375
                                             ).tolist()
    _warned(client, tmp_path, capsys, whole, r"every coordinate is a whole number")


def test_the_library_is_told_what_to_do_with_pixels_in_its_own_terms(client):
    """``rodforce.estimate`` takes mm and has no ``units`` field: its warning says what to
    do with pixel coordinates, and the HTTP reply names the request fields instead, the
    rest of the words the same."""
    import rodforce

    body = copy.deepcopy(KNOWN)
    body["centerline"]["points"] = (np.asarray(KNOWN["centerline"]["points"]) / 0.25).tolist()
    http = _units_warnings(client.post("/v1/estimate", json=body).json())
    lib = [w for w in rodforce.estimate(
        np.asarray(body["centerline"]["points"]), KNOWN["instrument"]["bending_stiffness_Nmm2"],
        KNOWN["contacts"]["known_positions_mm"], friction=KNOWN["friction"],
        method="known").warnings if w.startswith("centerline.units")]
    assert len(http) == len(lib) == 1
    assert "pixel_spacing_mm" not in lib[0] and "'px'" not in lib[0]
    assert lib[0].endswith("if the coordinates are pixels, multiply them by the pixel "
                           "spacing (mm)")
    assert http[0] == lib[0].replace("multiply them by the pixel spacing (mm)",
                                     "set units 'px' and pixel_spacing_mm")


def _units_warnings(reply: dict) -> list[str]:
    return [w for w in reply["warnings"] if w.startswith("centerline.units")]


def _scaled(body: dict, per_mm: float) -> dict:
    """``body`` with every coordinate and position in a unit of ``per_mm`` per mm."""
    out = copy.deepcopy(body)
    out["centerline"]["points"] = (np.asarray(body["centerline"]["points"]) * per_mm).tolist()
    rest = body["instrument"].get("rest_shape")
    if rest:
        out["instrument"]["rest_shape"]["points"] = (np.asarray(rest["points"]) * per_mm
                                                     ).tolist()
    out["contacts"]["known_positions_mm"] = [s * per_mm
                                             for s in body["contacts"]["known_positions_mm"]]
    return out


def _jtip() -> dict:
    """A J-tipped wire (R = 2 mm at rest, 10 mN at 60 mm, 0.1 mm noise), in mm."""
    points, rest = jtip_frame(2.0)
    body = copy.deepcopy(KNOWN)
    body["centerline"]["points"] = (points + np.random.default_rng(2).normal(
        0.0, 0.1, points.shape)).tolist()
    body["instrument"]["rest_shape"] = {"points": rest.tolist()}
    body["contacts"]["known_positions_mm"] = [60.0]
    body["friction"] = {"coefficient": 0.3, "sliding": "unknown"}
    return body


def _distal_40mm() -> dict:
    """The distal 40 mm of the example with 0.25 mm of noise (a coarse segmentation), mm."""
    pts = np.asarray(KNOWN["centerline"]["points"])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    pts = pts[s <= 40.0]
    body = copy.deepcopy(KNOWN)
    body["centerline"]["points"] = (pts + np.random.default_rng(4).normal(
        0.0, 0.2, pts.shape)).tolist()
    body["contacts"]["known_positions_mm"] = [20.0]
    return body


def test_coordinates_in_cm_sent_as_mm(client, tmp_path, capsys):
    # a J-tipped wire is plausible in mm ...
    jtip = _jtip()
    r = client.post("/v1/estimate", json=jtip)
    assert r.status_code == 200 and _units_warnings(r.json()) == [], r.text
    # ... in cm its hook is 0.2 mm across: tighter than any wire bends
    cm = _scaled(jtip, 0.1)
    reply = _warned(client, tmp_path, capsys, cm, r"^centerline\.units: the centerline bends "
                    r"with a radius of 0\.\d+ mm at 0\.\d mm from the tip, tighter than a "
                    r"guidewire or catheter bends without kinking \(1 mm\); if the coordinates "
                    r"are in cm or inches, convert them to mm")
    assert not [w for w in reply["warnings"] if w.startswith("forces: ")]  # 1 N: no hint
    # the example frame bends no tighter than 80 mm (8 in cm): its forces give cm away
    _warned(client, tmp_path, capsys, _scaled(KNOWN, 0.1),
            r"^forces: \d+ mN is more than a guidewire or catheter can bear")


def test_coordinates_in_tenths_of_a_mm_sent_as_mm(client, tmp_path, capsys):
    # the distal 40 mm of the example, coarsely segmented, is plausible in mm ...
    body = _distal_40mm()
    r = client.post("/v1/estimate", json=body)
    assert r.status_code == 200 and _units_warnings(r.json()) == [], r.text
    # ... in 0.1 mm (or pixels of 0.1 mm): 400 mm long, so only its noise tells
    reply = _warned(client, tmp_path, capsys, _scaled(body, 10.0),
                    r"^centerline\.units: the points scatter by [\d.]+ mm per coordinate "
                    r"\(fit\.point_noise_mm\), more than the segmentation of a fluoroscopy "
                    r"image errs")
    quoted = float(re.search(r"scatter by ([\d.]+) mm", _units_warnings(reply)[0]).group(1))
    assert quoted == pytest.approx(reply["fit"]["point_noise_mm"], rel=5e-3)
    assert 1.5 < quoted < 3.5
    assert len(_units_warnings(reply)) == 1  # not the length: the noise


def test_unknown_solver_is_refused_whatever_the_method(client, tmp_path, capsys):
    for base in (KNOWN, UNKNOWN):
        _refused(client, tmp_path, capsys, {**base, "solver": "no-such-solver"}, "solver",
                 "unknown solver 'no-such-solver'; installed: .*clarabel")


def test_a_solver_known_positions_do_not_use_is_said(client, tmp_path, capsys):
    _warned(client, tmp_path, capsys, {**KNOWN, "solver": "osqp"},
            r"^solver: 'osqp' is not used with known positions")


def test_duplicate_points_are_counted(client, tmp_path, capsys):
    body = copy.deepcopy(KNOWN)
    body["centerline"]["points"] = [p for p in KNOWN["centerline"]["points"] for _ in (0, 1)]
    n = len(KNOWN["centerline"]["points"])
    reply = _warned(client, tmp_path, capsys, body, rf"^centerline\.points: {n} point\(s\) "
                    "repeating the one before were dropped")
    right = client.post("/v1/estimate", json=KNOWN).json()
    assert reply["forces"] == right["forces"]


def test_a_bare_slicer_document_says_how_to_wrap_it(client, tmp_path, capsys):
    doc = {"@schema": "https://raw.githubusercontent.com/slicer/slicer/master/Modules/"
                      "Loadable/Markups/Resources/Schema/markups-schema-v1.0.3.json#",
           "markups": [{"type": "Curve", "coordinateSystem": "LPS", "controlPoints": []}]}
    _refused(client, tmp_path, capsys, doc, "body",
             r'send it inside a request: \{"centerline": \{"slicer_markups"')


def test_numbers_as_strings_are_refused(client, tmp_path, capsys):
    body = copy.deepcopy(KNOWN)
    body["centerline"]["points"][3][1] = "21.3"
    _refused(client, tmp_path, capsys, body, "centerline.points[3][1]", "valid number")
    body = copy.deepcopy(KNOWN)
    body["contacts"]["known_positions_mm"] = ["47.6", 90.22]
    _refused(client, tmp_path, capsys, body, "contacts.known_positions_mm[0]", "valid number")


def test_reply_numbers_carry_no_rounding_noise(client):
    for body in (KNOWN, UNKNOWN):
        reply = client.post("/v1/estimate", json=body).json()
        scale = max(f["magnitude_mN"] for f in reply["forces"])
        for f in reply["forces"]:
            for v in (*f["force_mN"], f["normal_mN"], f["tangential_mN"]):
                assert v == 0.0 or abs(v) >= 1e-9 * scale, v
            for v in (*f["force_mN"], f["s_mm"], *f["position_mm"]):
                assert len(repr(v).lstrip("-").replace(".", "").lstrip("0")) <= 12, v
    # the example's first force sits on its sliding bound: exactly 0, not 5e-14
    assert client.post("/v1/estimate", json=KNOWN).json()["forces"][0]["tangential_mN"] == 0.0


def test_the_fit_warning_quotes_the_numbers_of_its_reply(client, tmp_path, capsys):
    body = copy.deepcopy(KNOWN)
    body["contacts"]["known_positions_mm"] = [47.6]  # the second contact left out
    reply = _warned(client, tmp_path, capsys, body, r"^fit: the residual per coordinate")
    warning = next(w for w in reply["warnings"] if w.startswith("fit:"))
    resid, ratio, noise = (float(x) for x in re.search(
        r"\(([\d.e-]+) mm, fit\.noise_sigma_mm\) is ([\d.]+) times the noise seen in the "
        r"points \(([\d.e-]+) mm, fit\.point_noise_mm\)", warning).groups())
    fit = reply["fit"]
    assert resid == pytest.approx(fit["noise_sigma_mm"], rel=5e-3)
    assert noise == pytest.approx(fit["point_noise_mm"], rel=5e-3)
    assert ratio == pytest.approx(fit["noise_sigma_mm"] / fit["point_noise_mm"], abs=0.051)


def test_every_warning_names_a_field_and_is_one_sentence(client):
    bodies = [KNOWN, UNKNOWN, {**KNOWN, "solver": "osqp"},
              {**KNOWN, "contacts": {"known_positions_mm": [47.6]}},
              _scaled(_jtip(), 0.1), _scaled(_distal_40mm(), 10.0)]
    fields = ("centerline.", "instrument.", "contacts.", "friction.", "friction:", "solver",
              "method",
              "fit:", "forces:", "time_limit_ms", "anchor", "global:", "convex:", "paper:")
    for body in bodies:
        for w in client.post("/v1/estimate", json=body).json()["warnings"]:
            assert w.startswith(fields), w
            assert w.count(". ") == 0 and not w.endswith("."), w


def _dead_load_body(two_forces: bool, mu: float | None, seed: int) -> tuple[dict, np.ndarray]:
    """A simulated wire bent by dead loads pushing nearly along it (known positions,
    0.1 mm noise) as a request, and the true magnitudes (mN)."""
    from rodforce.solver.evaluation.extreme import dead_load_case

    rng = np.random.default_rng(seed)
    case = dead_load_case(rng, two_forces=two_forces)
    pts = case.noisy_points(0.1, rng)
    body = {"centerline": {"points": pts.tolist()},
            "instrument": {"bending_stiffness_Nmm2": 600.0},
            "contacts": {"known_positions_mm": [float(s) for s in case.true_s_mm]},
            "friction": {"coefficient": mu}, "method": "known"}
    return body, np.linalg.norm(case.true_forces_mN, axis=1)


def test_a_friction_rule_the_shape_contradicts_is_said_and_the_interval_holds_both(
        client, tmp_path, capsys):
    body, true = _dead_load_body(False, 0.3, 12)
    reply = _warned(client, tmp_path, capsys, body,
                    r"^friction: the shape wants tangential forces at s = [\d.]+ mm that "
                    r"friction\.coefficient 0\.3 forbid")
    (force,) = reply["forces"]
    lo, hi = force["ci95_range_mN"]
    assert abs(force["magnitude_mN"] - true[0]) > 0.1 * true[0]  # the rule's answer is off
    assert lo <= true[0] <= hi  # and the interval says how far


def test_two_loads_along_one_line_are_marked_not_identifiable(client, tmp_path, capsys):
    body, true = _dead_load_body(True, None, 12)
    reply = _warned(client, tmp_path, capsys, body,
                    r"^forces: the data do not pin down the size of the force at s = "
                    r"[\d.]+, [\d.]+ mm .*identifiable: false")
    assert [f["identifiable"] for f in reply["forces"]] == [False, False]
    for f, m in zip(reply["forces"], true, strict=True):
        lo, hi = f["ci95_range_mN"]
        assert lo <= m <= hi and hi - lo > f["magnitude_mN"]
    # the example's well-seen contacts stay identifiable and get no such warning
    known = client.post("/v1/estimate", json=KNOWN).json()
    assert all(f["identifiable"] for f in known["forces"])
    assert not [w for w in known["warnings"] if w.startswith("forces:")]
