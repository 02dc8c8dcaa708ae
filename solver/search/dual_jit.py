"""Compiled per-support friction bounds of the exact search (numba).

The same bound as :func:`rodforce.solver.search.bounds.dual_bounds`, one support at a
time instead of numpy passes over batches of small matrices. For a support's Gram ``H``
(n, n) and ``g`` (n,) in the forces' local frames (n = K·d, tangential part first) and
the friction weights ``w`` (n,) (``ν_k`` on force k's tangential entry, ``−μ² ν_k`` on its
normal ones):

1. the best common multiplier ρ on a grid: ``q(ρ) = −½ gᵀ (H + ρ diag w)⁻¹ g`` wherever
   the matrix is numerically positive definite (each Cholesky pivot above
   ``PIVOT_TOL`` × its diagonal entry);
2. optionally one multiplier per force from there, by projected Newton steps on the
   concave dual (:func:`rodforce.solver.search.multipliers.best_multipliers`: 12 steps,
   each halved up to 6 times until it keeps the matrix positive definite and does not
   lower q);
3. the Lagrangian at the best multipliers minimized exactly over the sliding rule's
   half-spaces (every face of ``sign · F_t ≥ 0``; the face templates of
   :func:`rodforce.solver.fit.batch_qp._face_groups` without friction rows).

Every value is a valid lower bound (weak duality); the result is the largest of them.
Only which supports are pruned depends on it, never an answer: rounding differs from the
numpy version by ~1e-16 relative, far below the search's pruning margin (1e-8).

Why compiled: with a known anchor most supports stay open after the bulk bound; on a 2D
three-force frame 48 000 of them needed this bound at ~56 µs (common multiplier) and
~145 µs (per force) each as numpy batches, 9 s of the frame.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from rodforce.solver.fit.batch_qp import _FREE, _face_template
from rodforce.solver.fit.faces_jit import lu_solve, quadratic_value
from rodforce.solver.jit import njit


@njit()
def _cholesky(M, tol, L) -> bool:
    """Cholesky ``M = L Lᵀ`` into L; False when a pivot is ≤ ``tol`` × |M_jj| (then L is
    the identity, as ``multipliers.cholesky_batch`` leaves it)."""
    n = M.shape[0]
    L[:, :] = 0.0
    for j in range(n):
        piv = M[j, j]
        for k in range(j):
            piv -= L[j, k] * L[j, k]
        if not piv > tol * abs(M[j, j]):
            L[:, :] = 0.0
            for i in range(n):
                L[i, i] = 1.0
            return False
        r = np.sqrt(piv)
        L[j, j] = r
        for i in range(j + 1, n):
            v = M[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / r
    return True


@njit()
def _solve_chol(L, b, x) -> None:
    """x = (L Lᵀ)⁻¹ b."""
    n = L.shape[0]
    for i in range(n):
        v = b[i]
        for k in range(i):
            v -= L[i, k] * x[k]
        x[i] = v / L[i, i]
    for i in range(n - 1, -1, -1):
        v = x[i]
        for k in range(i + 1, n):
            v -= L[k, i] * x[k]
        x[i] = v / L[i, i]


@njit()
def _value(H, g, Wd, rho, tol, M, L, x) -> float:
    """q(ρ) = −½ gᵀx with x = (H + diag(Σ_k ρ_k W_k))⁻¹ g into x and its Cholesky into
    L; −inf where not positive definite."""
    n = H.shape[0]
    K = Wd.shape[0]
    M[:, :] = H
    for i in range(n):
        s = 0.0
        for k in range(K):
            s += Wd[k, i] * rho[k]
        M[i, i] += s
    ok = _cholesky(M, tol, L)
    _solve_chol(L, g, x)
    if not ok:
        return -np.inf
    q = 0.0
    for i in range(n):
        q += g[i] * x[i]
    return -0.5 * q


@njit()
def _newton(H, g, Wd, rho, tol, steps):  # pragma: no cover - compiled
    """Per-force multipliers from ``rho`` (K,) (changed in place): the best q found."""
    n = H.shape[0]
    K = Wd.shape[0]
    M, L, Lt = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
    x, xt, col = np.empty(n), np.empty(n), np.empty(n)
    Dx, MiDx = np.empty((K, n)), np.empty((K, n))
    grad, step, trial, rhs = np.empty(K), np.empty(K), np.empty(K), np.empty(K)
    A = np.empty((K, K))
    free = np.empty(K, dtype=np.bool_)
    for k in range(K):
        rho[k] = max(rho[k], 0.0)
    q = _value(H, g, Wd, rho, tol, M, L, x)
    ok = q > -np.inf
    for _ in range(steps):
        if not ok:
            break
        for k in range(K):
            s = 0.0
            for i in range(n):
                Dx[k, i] = Wd[k, i] * x[i]
                s += Dx[k, i] * x[i]
            grad[k] = 0.5 * s
            _solve_chol(L, Dx[k], col)
            MiDx[k, :] = col
        for k in range(K):
            free[k] = not (rho[k] <= 0.0 and grad[k] <= 0.0)
        scale = 0.0
        for k in range(K):
            for j in range(K):
                h = 0.0
                for i in range(n):
                    h -= Dx[k, i] * MiDx[j, i]
                A[k, j] = h if (free[k] and free[j]) else 0.0
            if not free[k]:
                A[k, k] -= 1.0
            scale = max(scale, abs(A[k, k]))
        scale = max(scale, 1e-300)
        for k in range(K):
            A[k, k] -= 1e-12 * scale
            rhs[k] = grad[k] if free[k] else 0.0
        if not lu_solve(A, rhs, step):
            break
        t, improved = 1.0, False
        for _b in range(6):
            for k in range(K):
                trial[k] = max(rho[k] - t * step[k], 0.0)
            qt = _value(H, g, Wd, trial, tol, M, Lt, xt)
            if qt > -np.inf and qt >= q:
                rho[:] = trial
                q = qt
                x[:] = xt
                L[:, :] = Lt
                improved = True
                break
            t *= 0.5
        ok = improved
    return q


@njit()
def _hull(Hb, g, sel, codes, sgn, d, Hf, gf, sol, uf) -> float:
    """min ½xᵀHb x − gᵀx over the sliding half-spaces: the best feasible face. Face c
    keeps the coordinates ``sel[c, a] ≥ 0`` (a selection: without friction rows every
    face basis of ``batch_qp._face_template`` is one), padded to n with unit pivots."""
    C, P = sel.shape
    K = codes.shape[1]
    tr = 0.0
    for i in range(P):
        tr += Hb[i, i]
    ridge = 1e-13 * tr / P
    best = np.inf
    for c in range(C):
        for a in range(P):
            ra = sel[c, a]
            gf[a] = g[ra] if ra >= 0 else 0.0
            for b in range(P):
                rb = sel[c, b]
                Hf[a, b] = Hb[ra, rb] if (ra >= 0 and rb >= 0) else 0.0
            Hf[a, a] += ridge + (1.0 if ra < 0 else 0.0)
        if not lu_solve(Hf, gf, sol):
            continue
        big = 0.0
        uf[:] = 0.0
        for a in range(P):
            if sel[c, a] >= 0:
                uf[sel[c, a]] = sol[a]
                big = max(big, abs(sol[a]))
        tol = 1e-9 * (1.0 + big)
        feasible = True
        for k in range(K):
            if codes[c, k] == _FREE and sgn[c] * uf[k * d] < -tol:
                feasible = False
        if not feasible:
            continue
        val = quadratic_value(Hb, g, uf)
        if val < best:
            best = val
    return best


@lru_cache(maxsize=32)
def sliding_faces(K: int, d: int, signs: tuple[int, ...]
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The faces of the sliding half-spaces for K forces in dimension d: ``sel`` (C, n),
    ``codes`` (C, K), ``sgn`` (C,) for :func:`dual_values` (the templates of
    ``batch_qp`` without friction rows)."""
    B0, _, _, codes, sgn = _face_template(K, d, "none", signs, False)
    return face_selection(B0), np.ascontiguousarray(codes, dtype=np.int64), sgn


def face_selection(basis: np.ndarray) -> np.ndarray:
    """``sel`` (C, n) of face bases (C, n, n) that select coordinates (one unit entry per
    used column, zero columns padded): the row of each column, −1 for padding."""
    C, n, _ = basis.shape
    sel = np.full((C, n), -1, dtype=np.int64)
    for c in range(C):
        for a in range(n):
            rows = np.flatnonzero(basis[c, :, a])
            if len(rows) > 1 or (len(rows) == 1 and basis[c, rows[0], a] != 1.0):
                raise ValueError("face basis is not a coordinate selection")
            if len(rows):
                sel[c, a] = rows[0]
    return sel


@njit()
def dual_values(Hl, gl, w, rhos, K, d, per_force, sel, codes, sgn,
                pivot_tol, steps):  # pragma: no cover - compiled
    """The bound (B,) of every support: Hl (B, n, n), gl (B, n), w (B, n) as above;
    ``rhos`` the common multipliers tried; the sliding faces as ``sel`` (C, n) (see
    :func:`face_selection`), ``codes`` (C, K), ``sgn`` (C,)."""
    B, n, _ = Hl.shape
    out = np.empty(B)
    M, L = np.empty((n, n)), np.empty((n, n))
    z, Hb = np.empty(n), np.empty((n, n))
    Wd = np.zeros((K, n))
    rho_k = np.empty(K)
    Hf, gf, sol, uf = np.empty((n, n)), np.empty(n), np.empty(n), np.empty(n)
    for b in range(B):
        H, g = Hl[b], gl[b]
        best, best_rho = -np.inf, np.nan
        for rho in rhos:
            M[:, :] = H
            for i in range(n):
                M[i, i] += rho * w[b, i]
            if not _cholesky(M, pivot_tol, L):
                continue
            val = 0.0
            for i in range(n):  # −½ ‖L⁻¹ g‖²
                v = g[i]
                for k in range(i):
                    v -= L[i, k] * z[k]
                z[i] = v / L[i, i]
                val += z[i] * z[i]
            val *= -0.5
            if val > best:
                best, best_rho = val, rho
        r0 = 0.0 if np.isnan(best_rho) else best_rho
        for i in range(n):
            Hb[i, i] = r0 * w[b, i]  # the shift, on the diagonal for now
        if per_force and K > 1:
            Wd[:, :] = 0.0
            for k in range(K):
                for i in range(k * d, (k + 1) * d):
                    Wd[k, i] = w[b, i]
                rho_k[k] = r0
            q = _newton(H, g, Wd, rho_k, pivot_tol, steps)
            if q > best:
                best = q
                for k in range(K):
                    for i in range(k * d, (k + 1) * d):
                        Hb[i, i] = Wd[k, i] * rho_k[k]
        if np.isfinite(best):
            for i in range(n):
                s = Hb[i, i]
                for j in range(n):
                    Hb[i, j] = H[i, j]
                Hb[i, i] += s
            hull = _hull(Hb, g, sel, codes, sgn, d, Hf, gf, sol, uf)
            best = max(best, hull)
        out[b] = best
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) :func:`dual_values` on a tiny batch."""
    n, K, d = 4, 2, 2
    sel, codes, sgn = sliding_faces(K, d, (1, -1))
    H = np.eye(n)[None].repeat(2, 0)
    dual_values(H, np.ones((2, n)), np.ones((2, n)), np.array([1e-6, 1e-4]), K, d, True,
                sel, codes, sgn, 1e-8, 2)
