"""One Lagrange multiplier per force for the friction bound of a support (``global``).

For a support of K forces the friction rule of force k is the quadratic constraint
``F_t,k² − μ² |F_n,k|² ≤ 0`` (the bowtie in 2D, the double cone in 3D). With
``D_k = ν_k blockdiag_k(t tᵀ − μ² P⊥)`` and multipliers ``λ_k = ρ_k ≥ 0`` the dual
function

    q(ρ) = min_x ½ xᵀ (H + Σ_k ρ_k D_k) x − gᵀx = −½ gᵀ M(ρ)⁻¹ g

is a valid lower bound of the constrained minimum wherever M(ρ) is positive definite
(weak duality), and concave in ρ. A common ρ for all forces (the grid of
:func:`rodforce.solver.search.bounds.dual_bounds`) is one line through that space; with a known
anchor the tangential parts are observable, the best multipliers differ between forces
by orders of magnitude, and the common one left bounds 13–58 σ² below the constrained
optimum (median over the open three-force supports of a frame), so 110 000 supports
had to be solved exactly (17 s). Per force, the bound meets the optimum to < 0.1 σ² on
the same supports. This module maximizes q over ρ ≥ 0 by projected Newton steps,
batched over supports.

Shapes: B supports, n = K·d unknowns, in each force's local frame (tangential first).
"""

from __future__ import annotations

import numpy as np


def cholesky_batch(M: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Batched Cholesky (B, n, n) → L and the mask of numerically positive definite
    blocks (each pivot above ``tol`` × its diagonal entry); failed blocks get an
    identity L."""
    B, n, _ = M.shape
    L = np.zeros_like(M)
    ok = np.ones(B, dtype=bool)
    for j in range(n):
        piv = M[:, j, j] - np.sum(L[:, j, :j] ** 2, axis=1)
        ok &= piv > tol * np.abs(M[:, j, j])
        r = np.sqrt(np.where(ok, piv, 1.0))
        L[:, j, j] = r
        if j + 1 < n:
            L[:, j + 1:, j] = (M[:, j + 1:, j] - np.einsum("bik,bk->bi", L[:, j + 1:, :j],
                                                          L[:, j, :j])) / r[:, None]
    L[~ok] = np.eye(n)
    return L, ok


def forward_batch(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """L⁻¹ b for batched lower-triangular L (B, n, n) and b (B, n) or (B, n, m)."""
    vec = b.ndim == 2
    y = (b[..., None] if vec else b).copy()
    for j in range(L.shape[1]):
        y[:, j] = (y[:, j] - np.einsum("bk,bkm->bm", L[:, j, :j], y[:, :j])) / L[:, j, j, None]
    return y[..., 0] if vec else y


def _solve(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(L Lᵀ)⁻¹ b for batched lower-triangular L (B, n, n) and b (B, n) or (B, n, m)."""
    vec = b.ndim == 2
    y = forward_batch(L, b[..., None] if vec else b)
    for j in range(L.shape[1] - 1, -1, -1):  # backward: Lᵀ x = z
        y[:, j] = (y[:, j] - np.einsum("bk,bkm->bm", L[:, j + 1:, j], y[:, j + 1:])) \
            / L[:, j, j, None]
    return y[..., 0] if vec else y


def _value(H, g, W, rho, tol):
    """q(ρ) (B,), the minimizer x (B, n), L and the positive-definite mask."""
    M = H + np.einsum("bkn,bk->bn", W, rho)[:, None, :] * np.eye(H.shape[1])
    L, ok = cholesky_batch(M, tol)
    x = _solve(L, g)
    return np.where(ok, -0.5 * np.sum(g * x, axis=1), -np.inf), x, L, ok


def best_multipliers(
    H: np.ndarray, g: np.ndarray, W: np.ndarray, rho0: np.ndarray, tol: float,
    steps: int = 12,
) -> tuple[np.ndarray, np.ndarray]:
    """Maximize the dual q(ρ) over ρ ≥ 0 from ``rho0``, per support.

    Parameters
    ----------
    H : (B, n, n) Gram in local frames; g : (B, n)
    W : (B, K, n) the diagonal of each D_k (zero outside force k's block)
    rho0 : (B, K) a start with M(ρ0) positive definite (e.g. the best common ρ)
    tol : pivot tolerance of the positive-definiteness test

    Returns
    -------
    q : (B,) the best dual value found (−inf where no start was positive definite);
        every value is q at a feasible ρ, hence a valid lower bound.
    rho : (B, K) where it was reached.
    """
    rho = np.maximum(np.asarray(rho0, float), 0.0)
    q, x, L, ok = _value(H, g, W, rho, tol)
    for _ in range(steps):
        live = ok.copy()
        if not np.any(live):
            break
        # ∂q/∂ρ_k = ½ xᵀD_k x; ∂²q/∂ρ_k∂ρ_j = −(D_k x)ᵀ M⁻¹ (D_j x)
        Dx = W * x[:, None, :]  # (B, K, n)
        grad = 0.5 * np.sum(Dx * x[:, None, :], axis=2)
        MiDx = _solve(L, Dx.transpose(0, 2, 1))  # (B, n, K)
        hess = -np.einsum("bkn,bnj->bkj", Dx, MiDx)
        # Multipliers at zero whose gradient points below zero stay there.
        free = ~((rho <= 0.0) & (grad <= 0.0))
        K = rho.shape[1]
        A = np.where(free[:, :, None] & free[:, None, :], hess, 0.0)
        A = A - np.eye(K) * (~free)[:, :, None]  # fixed ones: identity rows
        scale = np.maximum(np.abs(np.einsum("bkk->bk", A)).max(axis=1), 1e-300)
        A = A - 1e-12 * scale[:, None, None] * np.eye(K)  # keep it negative definite
        try:
            step = -np.linalg.solve(A, np.where(free, grad, 0.0)[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        t = np.ones(len(q))
        improved = np.zeros(len(q), dtype=bool)
        for _ in range(6):  # backtracking: stay positive definite and do not go down
            todo = live & ~improved
            if not np.any(todo):
                break
            trial = np.maximum(rho + t[:, None] * step, 0.0)
            qt, xt, Lt, okt = _value(H[todo], g[todo], W[todo], trial[todo], tol)
            better = okt & (qt >= q[todo])
            idx = np.flatnonzero(todo)[better]
            rho[idx], q[idx], x[idx], L[idx] = trial[idx], qt[better], xt[better], Lt[better]
            improved[idx] = True
            t[todo] *= 0.5
        ok &= improved
    return q, rho
