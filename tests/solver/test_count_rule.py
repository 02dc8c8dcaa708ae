"""The count rule's threshold (rodforce.solver.model.count_rule): path length, validity,
sharpness."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from rodforce.solver.evaluation.runs import problem_from_case, run_case
from rodforce.solver.methods.estimate import build_model
from rodforce.solver.model.count_rule import (
    FALSE_ALARM,
    count_penalty,
    path_length,
    rice_tail,
    select_count,
    smooth_noise_variance,
)
from rodforce.solver.model.grid import GridSystem, grid_for_problem


def _gram_of_columns(cols: np.ndarray) -> np.ndarray:
    """(M, q, M, q) Gram of data-space columns ``cols`` (M, q, n)."""
    return np.einsum("jan,kbn->jakb", cols, cols)


def test_path_length_of_a_turning_column_is_its_angle() -> None:
    # One column turning by 1.3 rad in a plane, with a varying norm (which must not count).
    theta = np.linspace(0.0, 1.3, 200)
    norm = 1.0 + 5.0 * theta
    cols = (norm[:, None] * np.stack([np.cos(theta), np.sin(theta), 0 * theta], 1))[:, None]
    assert abs(path_length(_gram_of_columns(cols)) - 1.3) < 1e-4
    # Two columns spanning a plane that tilts by 0.8 rad about one of them: one
    # principal angle moves, the other does not, so the rms speed is 0.8/√2.
    phi = np.linspace(0.0, 0.8, 200)
    e1 = np.tile([1.0, 0.0, 0.0, 0.0], (200, 1))
    e2 = np.stack([0 * phi, np.cos(phi), np.sin(phi), 0 * phi], 1)
    cols2 = np.stack([e1, 3.0 * e2 + 0.5 * e1], 1)  # a non-orthogonal basis of the plane
    assert abs(path_length(_gram_of_columns(cols2)) - 0.8 / np.sqrt(2)) < 1e-4


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 3000), st.sampled_from([1, 2, 3]), st.floats(0.0, 50.0))
def test_threshold_between_single_test_and_bonferroni(m, dof, length) -> None:
    tau = count_penalty(m, dof, path_length_rad=length)
    assert chi2.isf(FALSE_ALARM, dof) - 1e-6 <= tau <= count_penalty(m, dof) + 1e-9
    if tau < count_penalty(m, dof) - 1e-9:
        assert abs(rice_tail(tau, dof, length) - FALSE_ALARM) < 1e-6


def test_false_alarm_rate_on_a_real_design(cases) -> None:
    """Monte Carlo on a simulated frame's own grid: the largest single-force drop that
    white noise produces exceeds τ in at most 1 % of draws (valid), and in clearly
    more draws than the Bonferroni threshold allows (sharper)."""
    case = cases(31, 1, "planar")[0]
    prob = problem_from_case(case, case.sim.points_mm, method="global")
    model = build_model(prob)
    lin = model.first_linearization()
    s = grid_for_problem(prob)
    gs = GridSystem.build(model, s, lin)
    N = gs.normal_basis()  # (M, d, 1)
    A = model.project(model.design(lin, s))  # (n·d, M·d), anchor projected out
    cols = np.einsum("rjd,jd->jr", A.reshape(len(A), gs.M, gs.dim), N[:, :, 0])
    unit = cols / np.linalg.norm(cols, axis=1, keepdims=True)
    rng = np.random.default_rng(0)
    draws = 6000
    e = rng.normal(size=(A.shape[0], draws))  # white noise, σ = 1
    # The projected columns lie in P⊥'s range, so uᵀ P⊥ e = uᵀ e.
    stat = np.max((unit @ e) ** 2, axis=0)
    tau = count_penalty(gs.M, 1, path_length_rad=gs.path_length(1))
    bonf = count_penalty(gs.M, 1)
    rate, rate_bonf = np.mean(stat > tau), np.mean(stat > bonf)
    se = np.sqrt(FALSE_ALARM * (1 - FALSE_ALARM) / draws)
    print(f"tau {tau:.2f} (Bonferroni {bonf:.2f}); false alarms {rate:.4f} "
          f"(Bonferroni {rate_bonf:.4f}) over {draws} draws")
    assert rate <= FALSE_ALARM + 3 * se
    assert rate >= 0.3 * FALSE_ALARM > rate_bonf


# -- the noise at the columns' scale (correlated error) ---------------------------------
def _fitted_frame(cases):
    """A planar frame's case, model, first linearization, orthonormal basis of what a fit
    at the true contacts removes (nuisance and force columns), and the count penalty."""
    case = cases(31, 1, "planar")[0]
    prob = problem_from_case(case, case.sim.points_mm, method="global")
    model = build_model(prob)
    lin = model.first_linearization()
    A = model.project(model.design(lin, case.true_s_mm))
    Q = np.linalg.svd(np.hstack([model.Q, A]), full_matrices=False)[0]
    gs = GridSystem.build(model, grid_for_problem(prob), lin)
    tau = count_penalty(gs.M, 2, path_length_rad=gs.path_length(2))
    return case, model, lin, Q, tau


def test_smooth_noise_on_white_noise_is_a_calibrated_lower_bound(cases) -> None:
    """White noise through the fit: the estimate exceeds σ² in about α of the draws
    (a valid one-sided bound that does not raise the count rule's σ², and not a
    vacuous one), whatever the smooth directions the fit removed."""
    _, model, lin, Q, tau = _fitted_frame(cases)
    rng = np.random.default_rng(5)
    sigma, draws = 0.1, 1500
    above = 0
    for _ in range(draws):
        e = rng.normal(0.0, sigma, model.n * model.dim)
        r = (e - Q @ (Q.T @ e)).reshape(model.n, model.dim)
        above += smooth_noise_variance(r, Q, lin.tangents, tau) > sigma**2
    rate = above / draws
    se = np.sqrt(FALSE_ALARM * (1 - FALSE_ALARM) / draws)
    assert 0.2 * FALSE_ALARM < rate <= FALSE_ALARM + 3 * se, rate


def test_smooth_noise_sees_a_smooth_error(cases) -> None:
    """The benchmark's smooth segmentation error (0.1 mm peak, wavelengths 20–100 mm)
    through the same fit: the bound is many times its pointwise variance, which is
    what the drops of smooth columns scale with."""
    case, model, lin, Q, tau = _fitted_frame(cases)
    rng = np.random.default_rng(6)
    for _ in range(5):
        e = (case.correlated_noisy_points(0.1, rng) - case.sim.points_mm).ravel()
        r = e - Q @ (Q.T @ e)
        pointwise = float(r @ r) / (len(r) - Q.shape[1])
        v = smooth_noise_variance(r.reshape(model.n, model.dim), Q, lin.tangents, tau)
        assert v > 10.0 * pointwise, (v, pointwise)


def test_a_force_left_in_the_residual_raises_it_by_at_most_its_drop_over_tau(cases) -> None:
    """The lag rule's guarantee: a missing force's signal s (no noise) raises the
    estimate by at most ‖s‖²/τ (checked on the median, ``false_alarm=0.5``, i.e. about
    the point estimate, not only on the lower bound), so it cannot hide a force whose
    drop beats the penalty by much."""
    case, model, lin, Q, tau = _fitted_frame(cases)
    rng = np.random.default_rng(7)
    for s_k in (5.0, 40.0, 90.0, 135.0):
        if np.min(np.abs(case.true_s_mm - s_k)) < 10.0:
            continue
        a = model.project(model.design(lin, np.array([s_k]))) @ rng.normal(0.0, 50.0, 2)
        sig = a - Q @ (Q.T @ a)
        v = smooth_noise_variance(sig.reshape(model.n, model.dim), Q, lin.tangents, tau,
                                  false_alarm=0.5)
        assert 0.0 < v <= float(sig @ sig) / tau, (s_k, v, float(sig @ sig) / tau)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 400.0), min_size=2, max_size=4),
       st.lists(st.floats(0.0, 5.0), min_size=4, max_size=4))
def test_smooth_noise_never_adds_a_force(drops, smooth) -> None:
    """Measuring the noise per count can only lower the count: every σ² it uses is at
    least the plain rule's, and rss decreases with K."""
    rss = {1: 2000.0}
    for k, dr in enumerate(drops, start=2):
        rss[k] = rss[k - 1] - dr
    by_count = dict(zip(sorted(rss), smooth, strict=False))
    plain = select_count(rss, 1.0, 10**6, 141, 2, tau=12.0)
    assert select_count(rss, 1.0, 10**6, 141, 2, tau=12.0, smooth_s2=by_count) <= plain


def test_each_count_is_tested_with_its_own_residual_noise() -> None:
    # σ² = 1 (n_rows large: the largest model's residual variance is negligible).
    rss = {1: 1000.0, 2: 900.0, 3: 880.0}
    assert select_count(rss, 1.0, 10**6, 141, 2, tau=10.0) == 3
    # From K = 1 with σ² = 5 the best larger count is 2; from 2 with σ² = 3 the third
    # force's drop (20) is below τ σ² = 30, so the count stays at 2.
    assert select_count(rss, 1.0, 10**6, 141, 2, tau=10.0, smooth_s2={1: 5.0, 2: 3.0}) == 2
    # With the noise of count 2 at σ² (absent), the third force is accepted again.
    assert select_count(rss, 1.0, 10**6, 141, 2, tau=10.0, smooth_s2={1: 5.0}) == 3
    # A noise below σ² changes nothing.
    assert select_count(rss, 1.0, 10**6, 141, 2, tau=10.0, smooth_s2={1: 0.5, 2: 0.5}) == 3


@pytest.mark.slow
@pytest.mark.parametrize("method", ["global", "convex", "paper"])
def test_smooth_error_adds_no_force(cases, method) -> None:
    """Frames with the benchmark's smooth 0.1 mm error (``corr0.1``): with the pointwise
    σ² every method returned three forces on each (1 or 2 true); measured at the
    columns' scale, the count is the true one, the second force of the two-force frame
    included."""
    rng = np.random.default_rng(72)
    for case in cases(71, 5, "planar"):
        pts = case.correlated_noisy_points(0.1, rng)
        _, score = run_case(case, pts, method=method)
        assert score.n_est == score.n_true, (method, score.n_true, score.n_est)
