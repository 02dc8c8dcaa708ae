"""Candidate grids, the reduced Gram system, the noise estimate and the count rule."""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.constraints import SearchRange
from rodforce.solver.evaluation.runs import problem_from_case
from rodforce.solver.methods.estimate import build_model
from rodforce.solver.model.grid import (
    MAX_CANDIDATES,
    GridSystem,
    NormalSearch,
    candidate_grid,
    count_penalty,
    noise_sigma_mm,
    select_count,
)


def test_candidate_grid_covers_range_and_rejects_bad_spacing():
    s = candidate_grid(SearchRange(0.0, 140.0), 1.0)
    assert len(s) == 141 and s[0] == 0.0 and s[-1] == 140.0
    s = candidate_grid(SearchRange(5.0, 20.5), 2.0)
    assert s[-1] == 20.5 and np.all(np.diff(s) <= 2.0 + 1e-12)
    with pytest.raises(ValueError, match="^contacts.grid_spacing_mm"):
        candidate_grid(SearchRange(0.0, 190.0), 190.0 / (MAX_CANDIDATES + 10))
    with pytest.raises(ValueError, match="^contacts.grid_spacing_mm"):
        candidate_grid(SearchRange(0.0, 10.0), 0.0)


@pytest.mark.parametrize("sigma", [0.05, 0.1, 0.25])
def test_noise_estimate_recovers_sigma(cases, sigma):
    rng = np.random.default_rng(7)
    est = [noise_sigma_mm(c.noisy_points(sigma, rng)) for c in cases(101, 4, "planar")]
    assert np.all(np.abs(np.array(est) / sigma - 1.0) < 0.12)


@pytest.fixture(scope="module")
def system(cases):
    case = cases(101, 1, "planar")[0]
    rng = np.random.default_rng(1)
    model = build_model(problem_from_case(case, case.noisy_points(0.1, rng), method="convex"))
    gs = GridSystem.build(model, candidate_grid(SearchRange(0.0, 140.0), 2.0))
    return model, gs


def test_gram_residual_matches_the_design(system):
    model, gs = system
    lin = model.first_linearization()
    A = model.project(model.design(lin, gs.s_mm))
    yr = model.project(model.y - model.offset(lin))
    rng = np.random.default_rng(2)
    for _ in range(5):
        F = np.zeros(gs.M * gs.dim)
        F[rng.choice(len(F), 6, replace=False)] = rng.normal(0, 50, 6)
        r = yr - A @ F
        assert gs.rss(F) == pytest.approx(r @ r, rel=1e-9, abs=1e-9)
        R, c = gs.factor()
        beta = gs.ridge()
        lhs = np.sum((R @ F - c) ** 2) + (gs.yy - c @ c)
        assert lhs == pytest.approx(r @ r + beta * F @ F, rel=1e-7, abs=1e-7)


def test_normal_search_profiles_match_direct_fits(system):
    _, gs = system
    search = NormalSearch(gs, 10.0)
    base = np.array([10, 40])
    prof = search.add_profile(base)
    for j in (0, 25, 60):
        direct = search.fit(np.sort(np.append(base, j)))[0]
        if np.isfinite(prof[j]):
            assert prof[j] == pytest.approx(direct, rel=1e-8)
    assert np.isinf(prof[base[0] + 1])  # closer than the spacing
    idx, rss = search.exchange(np.array([5, 30]))
    assert rss <= search.fit(np.array([5, 30]))[0] + 1e-12
    s_ref, rss_ref = search.refine(idx)
    assert rss_ref <= rss + 1e-12
    assert np.all(np.abs(s_ref - gs.s_mm[idx]) <= 0.5 * 2.0 + 1e-9)


def test_count_rule_adds_only_significant_forces():
    tau = count_penalty(141, 1)
    assert count_penalty(1000, 1) > tau > count_penalty(10, 1)
    s2 = 0.1**2
    rss = {1: 20.0, 2: 10.0, 3: 10.0 - 0.5 * tau * s2}
    assert select_count(rss, 0.1, 1064, 141, 1) == 2
    rss[3] = 10.0 - 1.5 * tau * s2
    assert select_count(rss, 0.1, 1064, 141, 1) == 3
    # Misfit well above the noise estimate raises the bar instead of adding forces.
    assert select_count({1: 10.0, 2: 9.8}, 0.1, 1064, 141, 1) == 2
    assert select_count({1: 30.0, 2: 29.8}, 0.1, 1064, 141, 1) == 1
