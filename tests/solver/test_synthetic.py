"""Tests of the synthetic case generator: determinism, ranges, rejection, regeneration."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from rodforce.solver.evaluation.synthetic import (
    FAMILIES,
    bend_angle_deg,
    make_case,
    make_cases,
    self_contact,
)
from rodforce.solver.simulate.rod import simulate_from_dict

N_PER_FAMILY = 6


@pytest.fixture(scope="module")
def cases() -> dict[str, list]:
    return {fam: make_cases(2024, N_PER_FAMILY, fam) for fam in FAMILIES}


def test_same_seed_same_cases_other_seed_other_cases():
    a = make_cases(11, 3, "planar")
    b = make_cases(11, 3, "planar")
    c = make_cases(12, 3, "planar")
    for x, y in zip(a, b, strict=True):
        assert x.loads == y.loads and x.mu == y.mu
        assert np.array_equal(x.sim.points_mm, y.sim.points_mm)
    assert any(x.loads != z.loads for x, z in zip(a, c, strict=True))


@pytest.mark.parametrize("family", FAMILIES)
def test_cases_respect_the_paper_ranges(cases, family):
    for case in cases[family]:
        dim = 3 if family == "3d" else 2
        assert case.dim == dim and case.sim.points_mm.shape == (532, dim)
        assert case.rod.length_mm == 200.0
        assert case.sim.converged
        assert np.allclose(case.sim.points_mm[-1], 0.0)
        assert np.allclose(case.sim.tangents[-1], np.eye(dim)[0])
        k = len(case.loads)
        assert (k == 3) if family == "three_forces" else (k == 2 if family == "3d" else 1 <= k <= 2)
        s = case.true_s_mm
        assert np.all((s >= 0.0) & (s <= 139.0))
        assert np.all(np.diff(np.sort(s)) >= 10.0 - 1e-9)
        fn = np.abs(case.true_normal_mN)
        assert np.all((fn >= 8.0 - 1e-9) & (fn <= 577.0 + 1e-9))
        ft = case.true_tangential_mN
        assert 0.0 <= case.mu <= 0.3
        assert np.all(np.abs(ft) <= case.mu * fn * (1 + 1e-9))
        assert np.all(np.sign(ft[ft != 0]) == case.sliding_sign)  # no cancelling friction
        assert case.bend_deg <= 60.0
        assert bend_angle_deg(case.sim.tangents) == pytest.approx(case.bend_deg)
        assert not self_contact(case.sim.points_mm, case.sim.s_mm)
        # the truth is the simulator's realized force, consistent with its parts w.r.t. the
        # tangent at the load (interpolated here from the centreline by a cubic spline)
        t = CubicSpline(case.sim.s_mm, case.sim.points_mm)(s, 1)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        scale = np.abs(case.true_forces_mN).max()
        assert np.allclose(np.sum(case.true_forces_mN * t, axis=1), ft, atol=1e-5 * scale)
        assert np.allclose(np.linalg.norm(case.true_forces_mN, axis=1), np.hypot(fn, ft))


def test_forces_span_small_and_large(cases):
    fn = np.concatenate([np.abs(c.true_normal_mN) for fam in FAMILIES for c in cases[fam]])
    assert fn.min() < 30.0 and fn.max() > 150.0


def test_families_have_their_features(cases):
    for c in cases["soft_tip"]:
        assert c.ei_table[0] == (0.0, 120.0) and c.ei_table[1] == (30.0, 120.0)
        assert c.ei_table[-1] == (200.0, 600.0)
    for c in cases["planar"]:
        assert c.ei_table == [(0.0, 600.0), (200.0, 600.0)] and c.rest_points_mm is None
    for c in cases["3d"]:  # genuinely out of plane: RMS distance to the best-fit plane
        centred = c.sim.points_mm - c.sim.points_mm.mean(axis=0)
        assert np.linalg.svd(centred, compute_uv=False)[-1] / np.sqrt(len(centred)) >= 0.1
    for c in cases["preshaped"]:
        rest = c.rest_points_mm
        assert rest is not None and rest.shape == c.sim.points_mm.shape
        assert bend_angle_deg(np.gradient(rest, axis=0)) > 5.0  # really curved at rest
        assert np.max(np.abs(rest - c.sim.points_mm)) > 1e-3  # and the loads deform it


def test_regenerating_from_the_spec_reproduces_the_points(cases):
    for fam in FAMILIES:
        case = cases[fam][0]
        spec = json.loads(json.dumps(case.to_simulate_spec()))
        again = simulate_from_dict(spec)
        assert np.max(np.abs(again.points_mm - case.sim.points_mm)) < 1e-9
        assert np.allclose(again.forces_mN, case.true_forces_mN, rtol=0, atol=1e-9)
        json.dumps(case.to_dict())  # a fixture can be written


def test_bend_limit_is_enforced_by_rejection():
    rng = np.random.default_rng(5)
    for _ in range(5):
        case = make_case(rng, family="planar", max_bend_deg=15.0)
        assert case.bend_deg <= 15.0


def test_noise_models():
    case = make_cases(3, 1, "planar")[0]
    rng = np.random.default_rng(0)
    noisy = case.noisy_points(0.1, rng)
    err = noisy - case.sim.points_mm
    assert err.std() == pytest.approx(0.1, rel=0.1)
    assert abs(err.mean()) < 0.02
    corr = case.correlated_noisy_points(0.1, rng) - case.sim.points_mm
    assert np.max(np.linalg.norm(corr, axis=1)) == pytest.approx(0.1, rel=1e-12)
    assert np.max(np.abs(np.sum(corr * case.sim.tangents, axis=1))) < 1e-12  # lateral
    # smooth: node-to-node change far below iid noise of the same amplitude
    assert np.max(np.abs(np.diff(corr, axis=0))) < 0.1 * 0.1


def test_self_contact_detects_a_loop():
    s = np.linspace(0.0, 200.0, 532)
    straight = np.stack([s - 200.0, np.zeros_like(s)], axis=1)
    assert not self_contact(straight, s)
    u = 2 * np.pi * s / 100.0  # two full turns of a 100 mm circle: the wire lies on itself
    loop = np.stack([np.sin(u), 1 - np.cos(u)], axis=1) * (100.0 / (2 * np.pi))
    assert self_contact(loop, s)


def test_bad_family_raises():
    with pytest.raises(ValueError, match="family"):
        make_case(np.random.default_rng(0), family="spiral")
