"""Stiffness calibration against the nonlinear simulator (never the linear model against
itself): a constant EI and a soft tip recovered, segments the frames cannot determine said
so, intervals that cover, bad input named, the library's dict API.
"""

from __future__ import annotations

import numpy as np
import pytest

import rodforce
from rodforce.errors import InputError
from rodforce.solver.evaluation.calibration import make_wire, noisy, request_frames
from rodforce.solver.simulate import PointLoad, Rod, simulate


def _frames(sims, rng, white_mm=0.1):
    return [{"points_mm": noisy(sim, rng, white_mm),
             "loads": [{"s_mm": float(s), "force_mN": f.tolist()}
                       for s, f in zip(sim.load_s_mm, sim.forces_mN, strict=True)]}
            for sim in sims]


@pytest.fixture(scope="module")
def uniform_wire():
    return make_wire(np.random.default_rng(3), "uniform", 3, n_held_back=0)


def test_constant_ei_recovered_with_an_interval_that_covers(uniform_wire):
    w = uniform_wire
    cal = rodforce.calibrate(request_frames(w, np.random.default_rng(30)))
    p = cal.profile
    ei = p.bending_stiffness_Nmm2[0, 1]
    lo, hi = p.ci95_Nmm2[0, 1:]
    assert abs(ei / w.body_Nmm2 - 1) < 0.02
    assert lo <= w.body_Nmm2 <= hi
    assert hi - lo < 0.05 * ei  # an interval that says something
    assert cal.fit.converged and cal.warnings == []
    reply = cal.to_dict()
    assert reply["profile"]["kind"] == "constant"
    assert len(reply["fit"]["frames"]) == 3 and reply["fit"]["frames"][0]["shape_mm"]


def test_interval_coverage_sanity(uniform_wire):
    """Twelve noise draws of one wire: the 95 % intervals cover the truth in most, and
    their width is of the order of the estimates' scatter (not 10× it)."""
    rng = np.random.default_rng(31)
    w = uniform_wire
    est, covered, half = [], 0, []
    for _ in range(12):
        p = rodforce.calibrate(request_frames(w, rng)).profile
        lo, hi = p.ci95_Nmm2[0, 1:]
        est.append(p.bending_stiffness_Nmm2[0, 1])
        covered += lo <= w.body_Nmm2 <= hi
        half.append((hi - lo) / 2)
    assert covered >= 10
    ratio = np.mean(half) / (1.96 * np.std(est))
    assert 0.5 < ratio < 3.0, ratio


def test_soft_tip_recovered():
    rng = np.random.default_rng(7)
    w = make_wire(rng, "soft_tip", 5, n_held_back=0)
    p = rodforce.calibrate(request_frames(w, rng), "soft_tip").profile
    assert abs(p.tip_length_mm - w.tip_length_mm) < 3.0
    assert abs(p.tip_Nmm2 / w.tip_Nmm2 - 1) < 0.05
    assert abs(p.body_Nmm2 / w.body_Nmm2 - 1) < 0.05
    assert p.tip_length_ci95_mm[0] <= w.tip_length_mm <= p.tip_length_ci95_mm[1]
    # the table a request takes: a sharp step as two rows 1e-3 mm apart
    s = p.bending_stiffness_Nmm2[:, 0]
    assert np.isclose(s[2] - s[1], 1e-3) and s[1] == pytest.approx(p.tip_length_mm)
    result = rodforce.estimate(request_frames(w, rng)[0]["points_mm"],
                               p.bending_stiffness_Nmm2.tolist(),
                               [float(w.frames[0].load_s_mm[0])])
    assert result.forces  # the profile is accepted as instrument.bending_stiffness_Nmm2


def test_segment_without_a_load_distal_is_undetermined_and_warned():
    """Loads only at 60 mm and beyond: EI distal to them shows nowhere."""
    rod = Rod(length_mm=200.0, bending_stiffness_Nmm2=800.0)
    sims = [simulate(rod, [PointLoad(s, "dead", force_mN=(0.0, f))])
            for s, f in ((60.0, 300.0), (90.0, -400.0))]
    cal = rodforce.calibrate(_frames(sims, np.random.default_rng(1)), "table",
                             grid_mm=[0, 20, 40, 60, 80, 100, 140, 200])
    ci = cal.profile.ci95_Nmm2
    assert np.all(np.isnan(ci[ci[:, 0] < 40, 1:]))  # no bound at all there
    assert any("no frame has a load distal to s = 60.0 mm" in w for w in cal.warnings)
    assert cal.to_dict()["profile"]["ci95_Nmm2"][0][1:] == [None, None]
    body = cal.profile.stiffness_at(np.array([120.0]))[0]
    assert abs(body / 800.0 - 1) < 0.05


def test_too_little_bending_leaves_the_upper_end_open():
    """A 0.1 mN load on a stiff wire bends it by microns: EI may be anything above a
    bound, and the interval's upper end is null."""
    rod = Rod(length_mm=200.0, bending_stiffness_Nmm2=3000.0)
    sims = [simulate(rod, [PointLoad(100.0, "dead", force_mN=(0.0, 0.1))])]
    cal = rodforce.calibrate(_frames(sims, np.random.default_rng(2)))
    lo, hi = cal.profile.ci95_Nmm2[0, 1:]
    assert np.isnan(hi) and lo > 0
    assert any("too little" in w for w in cal.warnings)
    assert cal.to_dict()["profile"]["ci95_Nmm2"][0][2] is None


def test_soft_tip_proximal_to_every_load_is_said_to_be_unseen():
    """A 30 mm soft tip, loads at 80 and 120 mm only: nothing distal to 80 mm bends, so the
    fit finds no soft tip and says that a short one would not show."""
    rod = Rod(length_mm=200.0, bending_stiffness_Nmm2=[(0.0, 100.0), (30.0, 100.0),
                                                        (30.0, 900.0), (200.0, 900.0)])
    sims = [simulate(rod, [PointLoad(s, "dead", force_mN=(0.0, f))])
            for s, f in ((80.0, 300.0), (120.0, -300.0))]
    cal = rodforce.calibrate(_frames(sims, np.random.default_rng(4)), "soft_tip")
    assert abs(cal.profile.body_Nmm2 / 900.0 - 1) < 0.05
    assert any("show no soft tip" in w and "distal to s = 80.0 mm" in w for w in cal.warnings)


def test_reversed_points_are_turned_round_when_order_is_auto(uniform_wire):
    frames = request_frames(uniform_wire, np.random.default_rng(32))
    frames[1]["points_mm"] = frames[1]["points_mm"][::-1]
    frames[1]["order"] = "auto"
    cal = rodforce.calibrate(frames)
    assert cal.fit.frames[1].point_order == "base_to_tip"
    assert any("frames[1].centerline.order" in w for w in cal.warnings)
    assert abs(cal.profile.bending_stiffness_Nmm2[0, 1] / uniform_wire.body_Nmm2 - 1) < 0.02


def test_known_clamp(uniform_wire):
    anchor = {"mode": "known", "at": "base", "position_mm": [0.0, 0.0], "tangent": [1.0, 0.0]}
    cal = rodforce.calibrate(request_frames(uniform_wire, np.random.default_rng(33)),
                             anchor=anchor)
    assert abs(cal.profile.bending_stiffness_Nmm2[0, 1] / uniform_wire.body_Nmm2 - 1) < 0.02


def test_3d_frames():
    rod = Rod(length_mm=200.0, bending_stiffness_Nmm2=700.0, dim=3)
    sims = [simulate(rod, [PointLoad(s, "dead", force_mN=f) for s, f in loads])
            for loads in ([(40.0, (0.0, 150.0, 60.0))],
                          [(90.0, (0.0, -100.0, 250.0)), (20.0, (0.0, 80.0, 0.0))])]
    cal = rodforce.calibrate(_frames(sims, np.random.default_rng(5)))
    lo, hi = cal.profile.ci95_Nmm2[0, 1:]
    assert lo <= 700.0 <= hi and abs(cal.profile.bending_stiffness_Nmm2[0, 1] / 700 - 1) < 0.01


@pytest.mark.parametrize(("change", "field"), [
    (lambda f: f[1]["loads"][0].update(s_mm=250.0), "frames[1].loads[0].s_mm"),
    (lambda f: f[0]["loads"][0].update(s_mm=199.0), "frames[0].loads[0].s_mm"),
    (lambda f: f[0]["loads"][0].update(s_mm=-1.0), "frames[0].loads[0].s_mm"),
    (lambda f: f[2]["loads"][0].update(force_mN=[1.0, 2.0, 3.0]), "frames[2].loads[0].force_mN"),
    (lambda f: f[0]["loads"][0].pop("force_mN"), "frames[0].loads[0].force_mN"),
    (lambda f: f[1].update(points_mm=np.zeros((4, 2))), "frames[1].centerline.points"),
    (lambda f: f[1].update(colour="red"), "frames[1].colour"),
    (lambda f: [fr.update(loads=[]) for fr in f], "frames"),
])
def test_bad_input_names_frame_and_field(uniform_wire, change, field):
    frames = request_frames(uniform_wire, np.random.default_rng(34))
    change(frames)
    with pytest.raises(InputError) as exc:
        rodforce.calibrate(frames)
    assert exc.value.field == field
    if field.endswith("s_mm") and "199" in str(exc.value):
        assert "clamp" in str(exc.value)


def test_bad_profile_settings_are_named(uniform_wire):
    frames = request_frames(uniform_wire, np.random.default_rng(35))
    with pytest.raises(InputError) as exc:
        rodforce.calibrate(frames, "spline")
    assert exc.value.field == "profile.kind"
    with pytest.raises(InputError) as exc:
        rodforce.calibrate(frames, "table", grid_mm=[0.0, 50.0, 20.0])
    assert exc.value.field == "profile.grid_mm"
    with pytest.raises(InputError) as exc:
        rodforce.calibrate(frames, anchor={"mode": "known"})
    assert exc.value.field == "anchor"
