"""A low-rank factor of a grid Gram: the eigenpairs above a relative threshold.

The reduced Gram of a 1 mm candidate grid has a numerical rank far below its size
(≈ 33 of 282 in 2D): neighbouring candidates bend the wire almost alike. Both the
convex relaxation (:mod:`rodforce.solver.search.relaxation`) and the mixed-integer path
(:mod:`rodforce.solver.search.miqp`) write their fit term as ``‖R x − c‖²`` on the kept directions.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

EIG_REL_TOL = 1e-12
"""Eigenvalues below this fraction of the largest are dropped (flat directions no force
of plausible size excites above the noise)."""
CHOL_REL_TOL = 1e-14
"""Pivoted Cholesky stop, relative to the largest diagonal (:func:`low_rank_factor`)."""


def low_rank_factor(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``R = Λ^½ Vᵀ`` (r, n) and ``Λ`` (r,) of the eigenpairs of a PSD ``H`` (n, n) with
    eigenvalues above :data:`EIG_REL_TOL` of the largest (rows up to sign).

    The Gram has a numerical rank far below n (≈ 33 of 282 in 2D), so a full ``eigh``
    (3.7 ms) computes mostly discarded directions. Pivoted Cholesky ``Pᵀ H P ≈ C Cᵀ``
    (LAPACK ``dpstrf``, stopped below :data:`CHOL_REL_TOL` of the largest diagonal; C is
    n × ~100) leaves a remainder of norm ≈ 2e-4 of the eigenvalue threshold, as small as
    eigh's own rounding (ε λ_max), so ``C Cᵀ`` has H's eigenvalues above the threshold to
    that accuracy (Weyl) and the same rank unless one lies that close to it. They follow
    from the small ``Cᵀ C = W Λ Wᵀ``: ``V = P C W Λ^-½``, so ``R = Wᵀ Cᵀ Pᵀ``.
    """
    n = len(H)
    top = float(np.max(np.diag(H), initial=0.0))
    if top <= 0:  # H = 0 (PSD): no direction to keep
        return np.zeros((0, n)), np.zeros(0)
    C, piv, rank, _ = lapack.dpstrf(H, tol=CHOL_REL_TOL * top, lower=1)
    C = np.tril(C[:, :rank])
    lam, W = np.linalg.eigh(C.T @ C)
    keep = lam > EIG_REL_TOL * lam[-1]
    R = np.empty((int(keep.sum()), n))
    R[:, piv - 1] = W[:, keep].T @ C.T
    return R, lam[keep]


def whitened(H: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``R`` (r, n) and ``c`` (r,) with ``‖R x − c‖² = xᵀ H x − 2 gᵀ x + ‖c‖²`` on the
    kept directions (:func:`low_rank_factor`)."""
    R, lam = low_rank_factor(H)
    return R, (R @ g) / lam
