"""Tests of the nonlinear rod simulator against beam theory, published elastica tables and
checks computed here independently of the simulator (moments, kinematics, re-integration).

Geometry of every test unless stated: clamp at the origin, base tangent +x (tip → base),
so the unloaded tip is at (−L, 0) and a +y tip load must move the tip toward +y.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad, solve_ivp

from rodforce.solver.simulate.rod import PointLoad, Rod, simulate, simulate_from_dict
from tests.reference_solutions import (
    BUCKLED_CANTILEVER,
    CANTILEVER_TIP_LOAD,
    buckled_cantilever,
    cantilever_small_load,
    follower_tip_load,
    tip_load_elastica,
)

L, EI = 200.0, 600.0  # mm, N·mm²
EI_MN = 1000.0 * EI  # mN·mm²
TAPERED = [(0.0, 150.0), (30.0, 150.0), (90.0, 600.0), (200.0, 600.0)]


def ei_at(table, s):
    if np.isscalar(table):
        return np.full(np.shape(s), float(table))
    t = np.asarray(table, dtype=float)
    return np.interp(s, t[:, 0], t[:, 1])


def tip_angle(sim) -> float:
    return float(np.arctan2(sim.tangents[0, 1], sim.tangents[0, 0]))


# ------------------------------------------------------------------ small loads (Euler–Bernoulli)


def test_small_tip_load_matches_euler_bernoulli_and_moves_with_the_load():
    f = 0.05  # mN: alpha = F L²/EI ≈ 3e-3, nonlinear correction ~1e-6
    sim = simulate(Rod(), [PointLoad(0.0, "dead", force_mN=(0.0, f))])
    assert sim.converged
    expected = f * L**3 / (3.0 * EI_MN)
    tip = sim.points_mm[0]
    assert tip[1] > 0.0  # a +y load deflects the tip toward +y
    assert tip[1] == pytest.approx(expected, rel=5e-3)
    assert tip[1] == pytest.approx(expected, rel=1e-4)  # and much better than the bar
    assert tip[0] == pytest.approx(-L, abs=1e-3 * expected)
    # slope: the tip turns clockwise (θ < 0) by F L² / 2EI
    assert tip_angle(sim) == pytest.approx(-f * L**2 / (2 * EI_MN), rel=1e-4)


def test_small_load_at_mid_span_matches_beam_formulas():
    f, s_load = -0.05, 100.0  # −y load
    a = L - s_load  # distance from the clamp
    sim = simulate(Rod(), [PointLoad(s_load, "dead", force_mN=(0.0, f))])
    at_load, at_tip = cantilever_small_load(a, L)
    assert sim.load_points_mm[0, 1] < 0.0
    assert sim.load_points_mm[0, 1] == pytest.approx(f * at_load / EI_MN, rel=5e-3)
    assert sim.points_mm[0, 1] == pytest.approx(f * at_tip / EI_MN, rel=5e-3)
    assert sim.points_mm[0, 1] == pytest.approx(f * at_tip / EI_MN, rel=1e-4)
    # distal to the load the rod stays straight: no moment, no curvature
    distal = sim.s_mm < s_load
    assert np.max(np.abs(sim.curvature_per_mm[distal])) < 1e-12


def test_soft_tip_small_load_matches_unit_load_integral():
    # EI/5 over the last 30 mm as a true step (a jump in the table)
    table = [(0.0, EI / 5), (30.0, EI / 5), (30.0, EI), (L, EI)]
    f = 0.02

    def ei(s):
        return 1000.0 * (EI / 5 if s < 30.0 else EI)

    for s_load in (0.0, 12.5, 45.0):
        sim = simulate(Rod(bending_stiffness_Nmm2=table),
                       [PointLoad(s_load, "dead", force_mN=(0.0, f))])
        # virtual work: δ = ∫ M m / EI ds with M = F (s − s_F)+ and m the unit-load moment
        tip = quad(lambda s, sf=s_load: f * (s - sf) * s / ei(s), s_load, L,
                   points=[30.0], epsabs=0, epsrel=1e-12, limit=200)[0]
        at = quad(lambda s, sf=s_load: f * (s - sf) ** 2 / ei(s), s_load, L,
                  points=[30.0], epsabs=0, epsrel=1e-12, limit=200)[0]
        assert sim.points_mm[0, 1] == pytest.approx(tip, rel=5e-3)
        assert sim.points_mm[0, 1] == pytest.approx(tip, rel=1e-4)
        assert sim.load_points_mm[0, 1] == pytest.approx(at, rel=1e-4)
        # a soft part proximal to the load deflects more than a stiff one; distal, no effect
        stiff = simulate(Rod(), [PointLoad(s_load, "dead", force_mN=(0.0, f))])
        if s_load < 30.0:
            assert sim.points_mm[0, 1] > 1.002 * stiff.points_mm[0, 1]
        else:
            assert sim.points_mm[0, 1] == pytest.approx(stiff.points_mm[0, 1], rel=1e-12)


# ------------------------------------------------------------------ large deflection, published


def test_published_tables_agree_with_closed_forms():
    for alpha, (dv, dh) in CANTILEVER_TIP_LOAD.items():
        edv, edh, _ = tip_load_elastica(alpha)
        assert abs(edv - dv) <= 1.5e-5 and abs(edh - dh) <= 1.5e-5, alpha
    for angle, (ratio, f, xa) in BUCKLED_CANTILEVER.items():
        er, ef, exa = buckled_cantilever(angle)
        assert abs(er - ratio) <= 1.5e-3 and abs(ef - f) <= 1.5e-3 and abs(exa - xa) <= 1.5e-3


@pytest.mark.parametrize("alpha", sorted(CANTILEVER_TIP_LOAD))
def test_large_tip_load_matches_published_elastica(alpha):
    dv, dh = CANTILEVER_TIP_LOAD[alpha]
    f = alpha * EI_MN / L**2
    sim = simulate(Rod(), [PointLoad(0.0, "dead", force_mN=(0.0, f))])
    assert sim.converged
    tip = sim.points_mm[0]
    assert tip[1] / L == pytest.approx(dv, rel=5e-3)
    assert (tip[0] + L) / L == pytest.approx(dh, rel=5e-3)
    # and with the closed form, far tighter than the published digits
    edv, edh, phi0 = tip_load_elastica(alpha)
    assert tip[1] / L == pytest.approx(edv, rel=1e-7)
    assert (tip[0] + L) / L == pytest.approx(edh, rel=1e-7)
    assert -tip_angle(sim) == pytest.approx(phi0, rel=1e-7)


@pytest.mark.parametrize("angle", [120.0, 140.0, 160.0])
def test_buckled_column_beyond_90_degrees_matches_timoshenko(angle):
    ratio, f_over_l, xa_over_l = BUCKLED_CANTILEVER[angle]
    p = ratio * np.pi**2 * EI_MN / (4 * L**2)
    # axial (compressive, toward the clamp) with a 1e-4 lateral imperfection to pick a side
    sim = simulate(Rod(), [PointLoad(0.0, "dead", force_mN=(p, 1e-4 * p))])
    assert sim.converged, sim.message
    assert -np.degrees(tip_angle(sim)) == pytest.approx(angle, rel=5e-3)
    assert sim.points_mm[0, 1] / L == pytest.approx(f_over_l, rel=5e-3)
    assert -sim.points_mm[0, 0] / L == pytest.approx(xa_over_l, abs=5e-3)  # 0.5 % of L


def test_follower_tip_load_turns_120_degrees_as_the_closed_form():
    alpha, x_tip, y_tip = follower_tip_load(120.0)
    f = alpha * EI_MN / L**2
    sim = simulate(Rod(), [PointLoad(0.0, "contact", normal_mN=f)])
    assert sim.converged, sim.message
    assert sim.continuation_steps > 1  # a 120° bend needs continuation
    assert -np.degrees(tip_angle(sim)) == pytest.approx(120.0, rel=1e-6)
    assert sim.points_mm[0] / L == pytest.approx([x_tip, y_tip], abs=1e-7)
    # the realized force is normal to the deformed tip
    assert sim.forces_mN[0] @ sim.tangents[0] == pytest.approx(0.0, abs=1e-9 * f)
    assert sim.normal_mN[0] == pytest.approx(f)
    check_equilibrium(sim, EI)


def test_load_between_nodes_is_exact():
    # proximal to a dead load at s̃ the rod is a cantilever of length L − s̃ with a tip load
    s_load = 33.3333  # not on the 532-node grid
    sub = L - s_load
    alpha = 2.0
    f = alpha * EI_MN / sub**2
    sim = simulate(Rod(), [PointLoad(s_load, "dead", force_mN=(0.0, f))])
    assert np.min(np.abs(sim.s_mm - s_load)) > 0.05
    dv, dh, phi0 = tip_load_elastica(alpha)
    assert sim.load_points_mm[0] == pytest.approx([-sub + dh * sub, dv * sub], abs=1e-7)
    # the distal part is straight along the load-point tangent
    t_load = np.array([np.cos(-phi0), np.sin(-phi0)])
    assert sim.points_mm[0] == pytest.approx(sim.load_points_mm[0] - s_load * t_load, abs=1e-7)


# ------------------------------------------------------------------ equilibrium, independent


def independent_moments(sim) -> np.ndarray:
    """m(s) = Σ_{s̃_k < s} (p − p̃_k) × F_k from the simulator's outputs, (n, 3)."""
    dim = sim.points_mm.shape[1]
    m = np.zeros((len(sim.s_mm), 3))
    for sk, pk, fk in zip(sim.load_s_mm, sim.load_points_mm, sim.forces_mN, strict=True):
        arm = np.zeros((len(sim.s_mm), 3))
        arm[:, :dim] = sim.points_mm - pk
        arm[sim.s_mm <= sk] = 0.0
        m += np.cross(arm, np.pad(fk, (0, 3 - dim)))
    return m


def check_equilibrium(sim, table, kinks=()):
    """EI κ = m_⊥ at every node (1e-6 of max|m|), and κ, t, p mutually consistent."""
    dim = sim.points_mm.shape[1]
    m = independent_moments(sim)
    ei = 1000.0 * ei_at(table, sim.s_mm)
    t3 = np.pad(sim.tangents, ((0, 0), (0, 3 - dim)))
    m_perp = m - np.sum(m * t3, axis=1, keepdims=True) * t3
    if dim == 2:
        bending = ei * sim.curvature_per_mm
        err = bending - m[:, 2]
    else:
        bending = ei[:, None] * sim.curvature_per_mm
        err = bending - m_perp
    scale = np.max(np.abs(m))
    assert scale > 0
    assert np.max(np.abs(err)) <= 1e-6 * scale
    # kinematics by 4th-order differences, away from kinks (loads, EI breakpoints)
    h = sim.s_mm[1] - sim.s_mm[0]
    far = np.ones(len(sim.s_mm), bool)
    for s0 in [*sim.load_s_mm, *kinks]:
        far &= np.abs(sim.s_mm - s0) > 2.5 * h
    far[:2] = far[-2:] = False
    idx = np.nonzero(far)[0]

    def d4(y):
        return (-y[idx + 2] + 8 * y[idx + 1] - 8 * y[idx - 1] + y[idx - 2]) / (12 * h)

    assert np.max(np.abs(d4(sim.points_mm) - sim.tangents[idx])) < 1e-7  # FD truncation
    if dim == 2:
        theta = np.unwrap(np.arctan2(sim.tangents[:, 1], sim.tangents[:, 0]))
        dk = d4(theta) - sim.curvature_per_mm[idx]
    else:
        dk = d4(sim.tangents) - np.cross(sim.curvature_per_mm[idx], sim.tangents[idx])
    assert np.max(np.abs(dk)) <= 1e-6 * np.max(np.abs(sim.curvature_per_mm))


def reintegrate(sim, table):
    """Integrate p' = t, t' = ω × t from the clamp with the simulator's loads held fixed."""
    dim = sim.points_mm.shape[1]

    def rhs(s, y):
        p, t = y[:dim], y[dim:]
        m = np.zeros(3)
        for sk, pk, fk in zip(sim.load_s_mm, sim.load_points_mm, sim.forces_mN, strict=True):
            if sk < s:
                m += np.cross(np.pad(p - pk, (0, 3 - dim)), np.pad(fk, (0, 3 - dim)))
        w = m / (1000.0 * ei_at(table, s))
        dt = np.cross(w, np.pad(t, (0, 3 - dim)))[:dim]
        return np.concatenate([t, dt])

    y = np.concatenate([sim.points_mm[-1], sim.tangents[-1]])
    out = np.zeros_like(sim.points_mm)
    out[-1] = y[:dim]
    cuts = sorted({L, 0.0, *sim.load_s_mm}, reverse=True)
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        sel = np.nonzero((sim.s_mm < a) & (sim.s_mm >= b))[0][::-1]
        r = solve_ivp(rhs, (a, b), y, method="DOP853", t_eval=sim.s_mm[sel],
                      rtol=1e-12, atol=1e-12)
        out[sel] = r.y[:dim].T
        y = solve_ivp(rhs, (a, b), y, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    return out


def friction_loads(dim):
    if dim == 2:
        return [PointLoad(12.0, "contact", normal_mN=180.0, tangential_mN=40.0),
                PointLoad(57.7, "contact", normal_mN=-260.0, tangential_mN=60.0),
                PointLoad(101.3, "dead", force_mN=(-20.0, 90.0))]
    return [PointLoad(12.0, "contact", normal_mN=180.0, tangential_mN=40.0,
                      normal_direction=(0.0, 1.0, 0.2)),
            PointLoad(57.7, "contact", normal_mN=260.0, tangential_mN=60.0,
                      normal_direction=(0.0, -0.4, 1.0)),
            PointLoad(101.3, "dead", force_mN=(-20.0, 90.0, -40.0))]


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("table", [EI, TAPERED], ids=["constant", "tapered"])
def test_equilibrium_identity_with_friction_and_variable_stiffness(dim, table):
    rod = Rod(dim=dim, bending_stiffness_Nmm2=table)
    loads = friction_loads(dim)
    sim = simulate(rod, loads)
    assert sim.converged, sim.message
    assert sim.residual <= 1e-10
    check_equilibrium(sim, table, kinks=[30.0, 90.0])
    # the contact loads realize what was asked, w.r.t. the deformed tangent
    for k in (0, 1):
        assert sim.tangential_mN[k] == pytest.approx(loads[k].tangential_mN, rel=1e-12)
        assert sim.normal_mN[k] == pytest.approx(loads[k].normal_mN, rel=1e-12)
    assert sim.forces_mN[2] == pytest.approx(loads[2].force_mN, rel=1e-12)
    # the shape is an equilibrium: re-integrating from the clamp reproduces it
    assert np.max(np.abs(reintegrate(sim, table) - sim.points_mm)) < 1e-6
    if dim == 3:  # non-planar indeed
        assert np.ptp(sim.points_mm[:, 2]) > 1.0


def test_planar_case_posed_in_3d_gives_the_2d_answer():
    table = TAPERED
    loads2 = [PointLoad(12.0, "contact", normal_mN=180.0, tangential_mN=40.0),
              PointLoad(57.7, "contact", normal_mN=-260.0, tangential_mN=-60.0),
              PointLoad(101.3, "dead", force_mN=(-20.0, 90.0))]
    loads3 = [PointLoad(12.0, "contact", normal_mN=180.0, tangential_mN=40.0,
                        normal_direction=(0.0, 1.0, 0.0)),
              PointLoad(57.7, "contact", normal_mN=260.0, tangential_mN=-60.0,
                        normal_direction=(0.0, -1.0, 0.0)),
              PointLoad(101.3, "dead", force_mN=(-20.0, 90.0, 0.0))]
    s2 = simulate(Rod(bending_stiffness_Nmm2=table), loads2)
    s3 = simulate(Rod(dim=3, bending_stiffness_Nmm2=table), loads3)
    assert s2.converged and s3.converged
    assert np.max(np.abs(s3.points_mm[:, 2])) < 1e-12
    assert np.max(np.abs(s3.points_mm[:, :2] - s2.points_mm)) < 1e-8
    assert np.max(np.abs(s3.curvature_per_mm[:, 2] - s2.curvature_per_mm)) < 1e-10
    assert np.max(np.abs(s3.curvature_per_mm[:, :2])) < 1e-12
    assert np.max(np.abs(s3.moment_mNmm[:, 2] - s2.moment_mNmm)) < 1e-5
    assert np.max(np.abs(s2.points_mm[0] - [-L, 0.0])) > 10.0  # not a trivial shape


# ------------------------------------------------------------------ pre-shaped rods


def test_constant_rest_curvature_gives_a_circular_arc():
    k0 = 0.01  # 1/mm: radius 100 mm, 2 rad over the rod
    sim = simulate(Rod(rest_curvature_per_mm=lambda s: np.full_like(s, k0)), [])
    assert sim.converged
    u = k0 * (L - sim.s_mm)
    exact = np.stack([-np.sin(u) / k0, (1.0 - np.cos(u)) / k0], axis=1)
    assert np.max(np.abs(sim.points_mm - exact)) < 1e-9
    assert np.max(np.abs(np.linalg.norm(sim.points_mm - [0.0, 1 / k0], axis=1) - 1 / k0)) < 1e-9
    assert sim.curvature_per_mm == pytest.approx(np.full(len(sim.s_mm), k0), abs=1e-12)
    # same arc from a JSON table, and in 3D with k1 (in plane) and k2 (toward +z)
    tab = simulate_from_dict({"rod": {"rest_curvature_per_mm": [[0, k0], [L, k0]]}, "loads": []})
    assert np.max(np.abs(tab.points_mm - exact)) < 1e-9
    in_plane = simulate(Rod(dim=3, rest_curvature_per_mm=[(0, k0, 0.0), (L, k0, 0.0)]), [])
    assert np.max(np.abs(in_plane.points_mm[:, :2] - exact)) < 1e-9
    up = simulate(Rod(dim=3, rest_curvature_per_mm=[(0, 0.0, k0), (L, 0.0, k0)]), [])
    assert np.max(np.abs(up.points_mm[:, [0, 2]] - exact)) < 1e-9
    assert np.max(np.abs(up.points_mm[:, 1])) < 1e-9


def test_j_tip_rest_shape_and_loaded_equilibrium():
    # constant κ0 over the distal 25 mm, then straight: a jump handled as a breakpoint
    k0, c = 0.02, 25.0
    rest = [(0.0, k0), (c, k0), (c, 0.0), (L, 0.0)]
    sim = simulate(Rod(rest_curvature_per_mm=rest), [])
    assert -tip_angle(sim) == pytest.approx(k0 * c, rel=1e-12)
    straight = sim.s_mm >= c
    assert np.max(np.abs(sim.points_mm[straight, 1])) < 1e-12
    arc = sim.s_mm <= c
    centre = np.array([-(L - c), 1.0 / k0])  # κ0 > 0 curls the tip toward +y
    r = np.linalg.norm(sim.points_mm[arc] - centre, axis=1)
    assert np.max(np.abs(r - 1.0 / k0)) < 1e-9
    # loaded: EI (κ − κ0) = m with κ0 read back from the table
    loaded = simulate(Rod(rest_curvature_per_mm=rest),
                      [PointLoad(10.0, "contact", normal_mN=30.0, tangential_mN=-6.0)])
    k_rest = np.where(loaded.s_mm < c, k0, 0.0)
    m = independent_moments(loaded)[:, 2]
    assert np.max(np.abs(EI_MN * (loaded.curvature_per_mm - k_rest) - m)) < 1e-6 * np.max(
        np.abs(m))
    # 3D with the J in-plane matches 2D
    l3 = simulate(Rod(dim=3, rest_curvature_per_mm=[(s, k, 0.0) for s, k in rest]),
                  [PointLoad(10.0, "contact", normal_mN=30.0, tangential_mN=-6.0,
                             normal_direction=(0.0, 1.0, 0.0))])
    assert np.max(np.abs(l3.points_mm[:, :2] - loaded.points_mm)) < 1e-8


# ------------------------------------------------------------------ input, output


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: Rod(bending_stiffness_Nmm2=-5.0), "bending_stiffness_Nmm2"),
        (lambda: Rod(bending_stiffness_Nmm2=[(0, 600), (100, -1)]), "bending_stiffness_Nmm2"),
        (lambda: Rod(length_mm=0.0), "length_mm"),
        (lambda: Rod(dim=4), "dim"),
        (lambda: Rod(dim=3, base_tangent=(1.0, 0.0)), "base_tangent"),
        (lambda: simulate(Rod(), [PointLoad(200.0, normal_mN=1.0)]), "loads[0].s_mm"),
        (lambda: simulate(Rod(), [PointLoad(5.0), PointLoad(-1.0)]), "loads[1].s_mm"),
        (lambda: simulate(Rod(), [PointLoad(5.0, "dead", force_mN=(1.0, 2.0, 3.0))]),
         "loads[0].force_mN"),
        (lambda: simulate(Rod(dim=3), [PointLoad(5.0, normal_mN=3.0)]),
         "loads[0].normal_direction"),
        (lambda: PointLoad(5.0, "dead"), "force_mN"),
        (lambda: simulate_from_dict({"rod": {"bending_stiffness_Nmm2": -1}, "loads": []}),
         "rod.bending_stiffness_Nmm2"),
        (lambda: simulate_from_dict({"rod": {}, "loads": [{"s_mm": 250, "normal_mN": 1}]}),
         "loads[0].s_mm"),
        (lambda: simulate_from_dict({"rod": {"lenght_mm": 100}, "loads": []}), "rod.lenght_mm"),
        (lambda: simulate_from_dict(
            {"rod": {}, "loads": [{"s_mm": 5, "kind": "dead", "force_mN": [1, 2, 3]}]}),
         "loads[0].force_mN"),
        (lambda: simulate_from_dict({"rod": {"dim": 3, "rest_curvature_per_mm": [[0, 1e-3]]},
                                     "loads": []}), "rod.rest_curvature_per_mm"),
    ],
)
def test_bad_input_raises_value_error_naming_the_field(make, field):
    with pytest.raises(ValueError, match="^" + re.escape(field)):
        make()


def test_to_dict_is_json_and_from_dict_round_trips():
    spec = {
        "rod": {"length_mm": 150.0, "bending_stiffness_Nmm2": TAPERED, "dim": 3,
                "rest_curvature_per_mm": [[0, 0.01, 0.0], [20, 0.01, 0.0], [23, 0.0, 0.0],
                                          [150, 0.0, 0.0]]},
        "loads": [{"s_mm": 20.0, "normal_mN": 50.0, "tangential_mN": 5.0,
                   "normal_direction": [0, 0, 1]},
                  {"s_mm": 70.0, "kind": "dead", "force_mN": [0, 30, 0]}],
        "n_nodes": 301,
    }
    sim = simulate_from_dict(json.loads(json.dumps(spec)))
    assert sim.converged
    d = json.loads(json.dumps(sim.to_dict()))
    assert len(d["s_mm"]) == 301 and len(d["points_mm"][0]) == 3
    assert d["forces"][0]["normal_mN"] == pytest.approx(50.0)
    assert d["forces"][1]["force_mN"] == pytest.approx([0, 30, 0])
    assert d["points_mm"][-1] == pytest.approx([0, 0, 0])
    assert sim.s_mm[-1] == 150.0 and sim.s_mm[0] == 0.0
    assert np.allclose(np.linalg.norm(sim.tangents, axis=1), 1.0)
    assert np.ptp(sim.points_mm[:, 2]) > 1.0


def test_non_convergence_is_reported_not_hidden():
    # a 3D contact whose normal hint the tangent turns onto: the normal is undefined there
    sim = simulate(Rod(dim=3), [PointLoad(0.0, "contact", normal_mN=3000.0,
                                          normal_direction=(0.0, 1.0, 0.0))])
    assert not sim.converged
    assert sim.load_factor < 1.0
    assert "normal_direction" in sim.message


def test_3d_rest_curvature_rides_on_the_bishop_frame():
    k1 = 0.003  # constant in-plane rest curvature (34° over L), then loads out of plane
    rod = Rod(dim=3, rest_curvature_per_mm=[(0.0, k1, 0.0), (L, k1, 0.0)])
    sim = simulate(rod, [PointLoad(12.0, "contact", normal_mN=60.0, tangential_mN=10.0,
                                   normal_direction=(0.0, 0.0, 1.0)),
                         PointLoad(70.0, "dead", force_mN=(0.0, 40.0, -60.0))])
    assert sim.converged, sim.message
    m = independent_moments(sim)
    t = sim.tangents
    elastic = (m - np.sum(m * t, axis=1, keepdims=True) * t) / EI_MN
    rest = sim.curvature_per_mm - elastic  # must be k1 d1, d1 ⊥ t, |d1| = 1
    assert np.max(np.abs(np.linalg.norm(rest, axis=1) - k1)) < 1e-9
    assert np.max(np.abs(np.sum(rest * t, axis=1))) < 1e-9
    # d1 is parallel-transported: its derivative has no component ⊥ t (no twist)
    d1 = rest / k1
    h = sim.s_mm[1] - sim.s_mm[0]
    dd1 = np.gradient(d1, h, axis=0)
    twist = np.sum(dd1 * np.cross(t, d1), axis=1)  # rotation rate of d1 about t
    near_load = np.any(np.abs(sim.s_mm[:, None] - sim.load_s_mm[None, :]) < 2 * h, axis=1)
    assert np.max(np.abs(twist[~near_load][1:-1])) < 1e-5 * k1 / h
    assert np.ptp(sim.points_mm[:, 2]) > 1.0


@settings(max_examples=15, deadline=None, derandomize=True)
@given(
    # No subnormal loads (~1e-320 mN): their moments underflow, so the relative
    # equilibrium check would compare rounding with rounding.
    s=st.lists(st.floats(0.0, 150.0, allow_subnormal=False), min_size=1, max_size=3),
    fn=st.lists(st.floats(-200.0, 200.0, allow_subnormal=False), min_size=3, max_size=3),
    mu=st.floats(-0.3, 0.3, allow_subnormal=False),
    dim=st.sampled_from([2, 3]),
)
@pytest.mark.slow
def test_random_contact_loads_converge_to_an_equilibrium(s, fn, mu, dim):
    loads = []
    for k, sk in enumerate(s):
        hint = None if dim == 2 else (0.0, np.cos(k), np.sin(k))
        loads.append(PointLoad(sk, "contact", normal_mN=fn[k], tangential_mN=mu * abs(fn[k]),
                               normal_direction=hint))
    sim = simulate(Rod(dim=dim, bending_stiffness_Nmm2=TAPERED), loads)
    if not sim.converged:  # allowed only when reported, e.g. a 3D normal that degenerated
        assert sim.load_factor < 1.0 and sim.message
        return
    if np.max(np.abs(independent_moments(sim))) == 0.0:
        return  # all loads zero
    check_equilibrium(sim, TAPERED, kinks=[30.0, 90.0])
