"""Position intervals (``s_ci95_range_mm``, solver/position_uncertainty.py).

Their calibration on simulated frames is asserted with the accuracy test of ``global``
(tests/solver/test_global.py); here: the block reduction against a conic solver on the
full problem, and what the intervals look like on real fits.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rodforce.solver.evaluation.runs import run_case
from rodforce.solver.uncertainty.intervals import CHI2_1_95
from rodforce.solver.uncertainty.positions import profiled_intervals


def _random_problem(rng, K: int, d: int):
    n = K * d + K
    L = rng.normal(size=(n + 3, n))
    H = L.T @ L + 10 ** rng.uniform(-3, -1) * np.eye(n)
    g = rng.normal(size=n)
    x_hat = np.linalg.solve(H, g)[:K * d] + rng.normal(scale=0.3, size=K * d)
    rows = []
    for k in range(K):
        f = x_hat[k * d:(k + 1) * d]
        G = rng.normal(size=(int(rng.integers(0, 3)), d))
        h = G @ f + rng.uniform(0.0, 0.5, size=len(G))  # the estimate is feasible
        rows.append((G, h, None, None))
    return H, g, x_hat, rows


@pytest.mark.parametrize("d", [2, 3])
def test_block_reduction_matches_a_conic_solver_on_the_full_problem(d) -> None:
    """Each interval against the full profile set, solved directly:
    {z : (z − z*)ᵀ H (z − z*) ≤ q_k + χ²₁ σ², force k's rows}, every other force and
    shift free (z* the unconstrained optimum); CVXPY + Clarabel, no Schur complement.
    The position's interval is the range of δs_k exactly; the magnitude's holds the
    range of |F_k|: its lower end is the set's distance from 0 (convex, solved) or just
    below, its upper end above the maximum of c·F_k for the estimate's direction and
    random ones, and below the ellipsoid's farthest point over the covering cosine."""
    import cvxpy as cp

    from rodforce.solver.uncertainty.intervals import COVER_COS

    rng = np.random.default_rng(11 + d)
    sigma2 = 0.01
    for _ in range(12):
        K = int(rng.integers(1, 4))
        H, g, x_hat, rows = _random_problem(rng, K, d)
        s_hat = np.sort(rng.uniform(20.0, 120.0, K))
        mags, pos = profiled_intervals(s_hat, H, g, x_hat, sigma2, rows, (-1e9, 1e9))
        z_star = np.linalg.solve(H, g)
        for k in range(K):
            idx = np.r_[k * d:(k + 1) * d, K * d + k]
            P = np.linalg.inv(H)[np.ix_(idx, idx)]
            S = np.linalg.inv(P)
            f_hat = x_hat[k * d:(k + 1) * d]
            e = np.r_[f_hat, 0.0] - z_star[idx]
            bound = e @ S @ e + CHI2_1_95 * sigma2
            z = cp.Variable(len(g))
            G, h, _, _ = rows[k]
            cons = [cp.quad_form(z - z_star, cp.psd_wrap(H)) <= bound]
            cons += [G @ z[k * d:(k + 1) * d] <= h] if len(G) else []

            def solve(sense, objective, cons=cons):
                prob = cp.Problem(sense(objective), cons)
                prob.solve(solver=cp.CLARABEL)
                assert prob.status == "optimal"
                return float(prob.value)

            lo_s = solve(cp.Minimize, z[K * d + k]) + s_hat[k]
            hi_s = solve(cp.Maximize, z[K * d + k]) + s_hat[k]
            tol = 1e-5 * max(1.0, hi_s - lo_s)
            assert abs(pos[k, 0] - lo_s) < tol and abs(pos[k, 1] - hi_s) < tol

            F = z[k * d:(k + 1) * d]
            nearest = solve(cp.Minimize, cp.norm(F))
            width = mags[k, 1] - mags[k, 0]
            assert nearest - 0.05 * width - 1e-6 <= mags[k, 0] <= nearest + 1e-6
            c_all = np.vstack([f_hat / np.linalg.norm(f_hat), rng.normal(size=(4, d))])
            for c in c_all / np.linalg.norm(c_all, axis=1, keepdims=True):
                assert mags[k, 1] >= solve(cp.Maximize, c @ F) - 1e-6 * max(1.0, width)
            far = np.linalg.norm(z_star[idx][:d]) + np.sqrt(
                bound * np.linalg.eigvalsh(P[:d, :d]).max())
            assert mags[k, 1] <= far / COVER_COS[d] + 1e-9


def test_unconstrained_interval_is_the_profile_quadratic() -> None:
    """No rows and the estimate at the optimum: ŝ ± sqrt(χ²₁ σ² (H⁻¹)_ss)."""
    rng = np.random.default_rng(3)
    K, d = 2, 2
    H, _, _, _ = _random_problem(rng, K, d)
    z = np.r_[rng.normal(size=K * d), np.zeros(K)]
    g = H @ z
    rows = [(np.zeros((0, d)), np.zeros(0), None, None)] * K
    s_hat = np.array([30.0, 80.0])
    got = profiled_intervals(s_hat, H, g, z[:K * d], 0.04, rows, (0.0, 200.0))[1]
    half = np.sqrt(CHI2_1_95 * 0.04 * np.diag(np.linalg.inv(H))[K * d:])
    assert np.allclose(got, np.stack([s_hat - half, s_hat + half], 1), rtol=1e-9)


def test_intervals_are_clipped_to_the_search_range() -> None:
    rng = np.random.default_rng(5)
    H, g, x_hat, rows = _random_problem(rng, 1, 2)
    got = profiled_intervals(np.array([1.0]), H * 1e-6, g * 1e-6, x_hat, 1.0, rows,
                           (0.0, 9.0))[1]
    assert got[0, 0] == 0.0 and got[0, 1] <= 9.0


def test_search_methods_report_intervals_and_known_does_not(cases) -> None:
    """On a simulated two-force frame each estimated position lies in its interval and
    the intervals lie in the search range; with a fifth of the noise every interval is
    at most half as wide (the width follows σ); ``known`` was given the positions and
    has none."""
    case = cases(77, 12, "planar", 2)[8]  # 13 and 90 mN, 32 mm apart
    unit = np.random.default_rng(78).normal(size=case.sim.points_mm.shape)
    for method in ("global", "convex", "paper"):
        widths = {}
        for sigma in (0.1, 0.02):
            res, score = run_case(case, case.sim.points_mm + sigma * unit, method=method)
            assert score.count_right, (method, sigma)
            for f in res.forces:
                lo, hi = f.s_ci95_range_mm
                assert 0.0 <= lo <= f.s_mm <= hi <= case.sim.s_mm[-1] - 10.0 + 1e-9, method
            widths[sigma] = np.array([np.ptp(f.s_ci95_range_mm) for f in res.forces])
        assert np.all(widths[0.02] <= 0.5 * widths[0.1]), (method, widths)
    known, _ = run_case(case, case.sim.points_mm + 0.1 * unit, method="known")
    assert all(f.s_ci95_range_mm is None for f in known.forces)


def test_intervals_follow_the_shape_not_the_frame(cases) -> None:
    """A rigid motion of the input (free anchor) leaves every estimated position and its
    interval where it was: to rounding, and to the re-linearization's stopping tolerance
    (1e-4 mN), which moves the ends by ~1e-5 mm."""
    from rodforce.solver.evaluation.runs import problem_from_case
    from rodforce.solver.methods.estimate import estimate

    case = cases(77, 12, "planar", 2)[8]
    pts = case.noisy_points(0.1, np.random.default_rng(79))
    c, s = np.cos(2.1), np.sin(2.1)
    R = np.array([[c, -s], [s, c]])
    problem = problem_from_case(case, pts, method="global")
    base = estimate(problem)
    moved = estimate(replace(problem, points_mm=pts @ R.T + np.array([40.0, -300.0])))
    assert len(base.forces) == len(moved.forces) == 2
    for a, b in zip(base.forces, moved.forces, strict=True):
        assert abs(a.s_mm - b.s_mm) < 1e-6
        np.testing.assert_allclose(a.s_ci95_range_mm, b.s_ci95_range_mm, atol=1e-3)


def test_a_force_on_its_sliding_bound_keeps_proper_intervals(cases) -> None:
    """Regression: with ``inserting`` and a force whose tangential part sits at 0 (on the
    sliding bound), the cone's apex line in (F, δs) was reached through an elongated
    ellipsoid (P ~ 1e11) and rounding put every candidate end 1e-3 outside the active
    rows: both intervals collapsed to the estimate. CVXPY + Clarabel on those inputs:
    magnitude [0, 68.9] mN, shift [−10.7, 10.8] mm."""
    from rodforce.solver.evaluation.runs import problem_from_case
    from rodforce.solver.methods.estimate import estimate
    from rodforce.solver.problem import Friction

    case = cases(77, 12, "planar", 2)[8]
    pts = case.noisy_points(0.1, np.random.default_rng(1))
    problem = problem_from_case(case, pts, method="paper")
    res = estimate(replace(problem, friction=Friction(case.mu, "inserting")))
    assert len(res.forces) == 2
    for f in res.forces:
        lo, hi = f.s_ci95_range_mm
        assert lo < f.s_mm - 1.0 and hi > f.s_mm + 1.0
        m_lo, m_hi = f.ci95_range_mN
        assert m_lo < f.magnitude_mN - 1.0 and m_hi > f.magnitude_mN + 1.0


def test_a_failed_closed_form_falls_back_to_a_conic_solver(monkeypatch) -> None:
    """Never the point estimate as an interval: if the closed form returns nothing,
    :func:`checked_interval` solves the same set with CVXPY + Clarabel."""
    import rodforce.solver.uncertainty.intervals as unc

    rng = np.random.default_rng(21)
    checked = 0
    for _ in range(10):
        L = rng.normal(size=(3, 3))
        S = L @ L.T + 0.1 * np.eye(3)
        center, c = rng.normal(size=3), rng.normal(size=(2, 3))
        G = rng.normal(size=(2, 3))
        h = G @ center + rng.uniform(0.1, 1.0, size=2)  # the centre is feasible
        expected = unc.interval(S, center, 1.0, c, G, h)
        with monkeypatch.context() as m:
            m.setattr(unc, "interval", lambda *a, **k: (np.full(2, np.nan), np.full(2, np.nan)))
            got = unc.checked_interval(S, center, 1.0, c, G, h)
        np.testing.assert_allclose(got, expected, atol=1e-5)
        checked += 1
    assert checked == 10
