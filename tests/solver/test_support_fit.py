"""The constrained fit on a fixed support: friction sides, pruning, intervals."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rodforce.constraints.friction import FrictionCone, SlidingDirection
from rodforce.solver.fit.inner_cones import InnerCones
from rodforce.solver.fit.small_qp import ScaledQP
from rodforce.solver.fit.support_fit import _solve_pattern, constrained_forces, normal_directions_2d
from rodforce.solver.uncertainty.extremes import interval


def _random_problem(seed: int, K: int):
    rng = np.random.default_rng(seed)
    d = 2
    M = rng.normal(size=(40, K * d)) * rng.uniform(0.01, 3.0, size=K * d)
    H = M.T @ M
    x_true = rng.normal(size=K * d) * 50
    g = H @ x_true + M.T @ rng.normal(size=40)
    ang = rng.uniform(0, 2 * np.pi, size=K)
    tangents = np.stack([np.cos(ang), np.sin(ang)], 1)
    return H, g, tangents


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 3), st.sampled_from(["unknown", "inserting", "none"]),
       st.floats(0.0, 0.5))
def test_pruned_side_enumeration_is_exact(seed, K, sliding, mu) -> None:
    """The bound-pruned search finds the same optimum as solving every pattern."""
    H, g, tangents = _random_problem(seed, K)
    fr, sl = FrictionCone(mu), SlidingDirection(sliding)
    best = constrained_forces(H, g, tangents, fr, sl)
    brute = min(
        (
            _solve_pattern(
                InnerCones(ScaledQP.of(H, g), tangents, fr, sl.linear_rows(tangents, sg)),
                normal_directions_2d(tangents, sides), (sg, sides))
            for sg in sl.signs()
            for sides in itertools.product((1, -1), repeat=K)
        ),
        key=lambda r: np.inf if r is None else r.objective,
    )
    assert best is not None and brute is not None
    assert best.objective <= brute.objective + 1e-7 * (1 + abs(brute.objective))
    F = best.x.reshape(K, 2)
    assert fr.violation(F, tangents) <= 1e-6 * (1 + np.abs(F).max())
    assert sl.violation(F, tangents) <= 1e-6 * (1 + np.abs(F).max())


def test_interval_of_linear_function_over_cut_ellipse() -> None:
    """Compare the closed-form extremes with a dense sampling of the feasible set."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        L = rng.normal(size=(2, 2))
        S = L @ L.T + 0.1 * np.eye(2)
        center = rng.normal(size=2)
        c = rng.normal(size=2)
        c /= np.linalg.norm(c)
        G = rng.normal(size=(2, 2))
        h = G @ center + rng.uniform(-0.3, 1.0, size=2)
        lo, hi = interval(S, center, 1.0, c, G, h)
        # sample the ellipse interior densely
        w, V = np.linalg.eigh(S)
        r = np.sqrt(rng.uniform(0, 1, 200_000))
        th = rng.uniform(0, 2 * np.pi, 200_000)
        pts = center + (V @ (np.stack([r * np.cos(th), r * np.sin(th)]) / np.sqrt(w)[:, None])).T
        ok = np.all(pts @ G.T <= h, axis=1)
        if not ok.any():
            assert not np.isfinite(lo) or hi - lo < 1e-2
            continue
        vals = pts[ok] @ c
        assert lo <= vals.min() + 1e-9 and hi >= vals.max() - 1e-9
        assert vals.min() - lo < 2e-2 and hi - vals.max() < 2e-2


def test_empty_support_gives_no_force_and_the_full_residual(cases) -> None:
    from rodforce.solver.evaluation.runs import problem_from_case
    from rodforce.solver.fit.support_fit import fit_support
    from rodforce.solver.methods.common import friction_objects
    from rodforce.solver.methods.estimate import build_model

    case = cases(101, 1, "planar")[0]
    problem = problem_from_case(case, case.sim.points_mm)
    model = build_model(problem)
    fr, sl = friction_objects(problem)
    empty = fit_support(model, np.zeros(0), fr, sl)
    full = fit_support(model, np.sort(case.true_s_mm), fr, sl)
    assert empty.forces_mN.shape == (0, 2) and len(empty.ci95_magnitude()) == 0
    assert empty.rss > 100 * full.rss


def test_interval_matches_a_conic_solver_in_3d() -> None:
    """Closed-form extremes over an ellipsoid cut by half-spaces and an equality, against
    CVXPY + Clarabel on the same sets (empty sets included)."""
    import cvxpy as cp

    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(40):
        L = rng.normal(size=(3, 3))
        S = L @ L.T + 10 ** rng.uniform(-3, 0) * np.eye(3)
        center, c = rng.normal(size=3), rng.normal(size=3)
        c /= np.linalg.norm(c)
        G = rng.normal(size=(int(rng.integers(0, 5)), 3))
        h = G @ center + rng.uniform(-0.5, 1.0, size=len(G))
        A = rng.normal(size=(1, 3)) if rng.random() < 0.3 else np.zeros((0, 3))
        b = A @ center + rng.uniform(-0.2, 0.2, size=len(A))
        lo, hi = interval(S, center, 1.0, c, G, h, A, b)
        x = cp.Variable(3)
        cons = [cp.quad_form(x - center, S) <= 1.0]
        cons += [G @ x <= h] if len(G) else []
        cons += [A @ x == b] if len(A) else []
        ends = []
        for sense in (cp.Minimize, cp.Maximize):
            prob = cp.Problem(sense(c @ x), cons)
            prob.solve(solver=cp.CLARABEL)
            ends.append(prob.value if prob.status == "optimal" else np.nan)
        if not np.isfinite(ends[0]):
            assert not np.isfinite(lo)
            continue
        checked += 1
        assert abs(lo - ends[0]) < 1e-5 and abs(hi - ends[1]) < 1e-5
    assert checked >= 20


def test_a_force_the_friction_rule_forbids_is_said() -> None:
    """A dead load pushing nearly along the wire breaks μ = 0.3: the fit sits on the cone
    with a residual far above the free fit's, and says so; without a bound it does not."""
    from rodforce.solver.methods.estimate import estimate
    from rodforce.solver.problem import Contacts, Friction, Problem
    from rodforce.solver.simulate import PointLoad, Rod, simulate

    rod = Rod(length_mm=200.0, bending_stiffness_Nmm2=600.0, dim=2)
    f = 400.0 * np.array([np.cos(np.deg2rad(20.0)), np.sin(np.deg2rad(20.0))])
    sim = simulate(rod, [PointLoad(s_mm=30.0, kind="dead", force_mN=tuple(f))])
    assert sim.converged
    pts = sim.points_mm + np.random.default_rng(3).normal(0.0, 0.1, sim.points_mm.shape)

    def warnings(mu):
        res = estimate(Problem(points_mm=pts, stiffness_table=np.array([[0.0, 600.0]]),
                               contacts=Contacts(known_positions_mm=(30.0,)),
                               friction=Friction(mu, "unknown"), method="known"))
        return [w for w in res.warnings if w.startswith("friction:")]

    (said,) = warnings(0.3)
    assert "s = 30.0 mm" in said and "friction.coefficient 0.3" in said
    assert warnings(None) == []
