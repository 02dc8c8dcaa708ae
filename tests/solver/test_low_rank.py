"""The low-rank factor of the grid Gram (solver/low_rank.py)."""

from __future__ import annotations

import numpy as np

from rodforce.solver.model.low_rank import EIG_REL_TOL, low_rank_factor, whitened


def test_low_rank_factor_keeps_the_eigenvalues_above_the_threshold():
    """A spectrum falling over 30 decades (eigenvalues 10^(−k/3.9), none within 10 % of
    the threshold): the kept rank and eigenvalues are those above EIG_REL_TOL of the
    largest, and R is their factor."""
    rng = np.random.default_rng(5)
    n = 120
    Q = np.linalg.qr(rng.normal(size=(n, n)))[0]
    lam = 10.0 ** (-np.arange(n) / 3.9 + 0.1)
    H = (Q * lam) @ Q.T
    R, kept = low_rank_factor(0.5 * (H + H.T))
    want = np.sort(lam[lam > EIG_REL_TOL * lam[0]])
    assert len(kept) == len(want) == len(R)
    np.testing.assert_allclose(np.sort(kept), want, rtol=1e-9, atol=1e-14 * lam[0])
    Hk = (Q[:, : len(want)] * lam[: len(want)]) @ Q[:, : len(want)].T
    assert np.abs(R.T @ R - Hk).max() <= 1e-12 * lam[0]
    assert low_rank_factor(np.zeros((4, 4)))[0].shape == (0, 4)


def test_whitened_fit_term_equals_the_quadratic():
    rng = np.random.default_rng(6)
    B = rng.normal(size=(30, 8)) @ np.diag([1, 1, 1, 1e-3, 1e-4, 1e-9, 0, 0])
    H, g = B.T @ B, B.T @ rng.normal(size=30)
    R, c = whitened(H, g)
    x = rng.normal(size=8)
    lhs = np.sum((R @ x - c) ** 2)
    rhs = x @ H @ x - 2 * g @ x + c @ c
    assert abs(lhs - rhs) <= 1e-9 * (1 + abs(rhs))
