"""Compiled face enumeration of :func:`rodforce.solver.fit.batch_qp.solve_faces` (numba).

The same exact constrained minimum, support by support: for each face combination c of
the template (its basis columns span the face; zero columns padded with unit pivots)
the face's least-squares solution ``u = basis (basisᵀ H basis + ridge I + pad)⁻¹
basisᵀ g`` is kept when feasible (the sliding sign on free tangential parts, and in 2D
with friction the wedge and edge rules), and the best feasible face wins (the first one
at ties, as ``argmin``). A basis column has at most two entries (a free or normal
coordinate, or an edge ray ``σ μ t ± n``), stored as (row, coefficient) pairs.

Used for the search's batches (:data:`rodforce.solver.fit.batch_qp.COMPILED_FROM`
supports and more); single supports (the polish) keep the numpy path. The two round
differently (LU with partial pivoting here, LAPACK's there): ~1e-15 relative, and only
which support is best on the grid can depend on it, never the final fit.
"""

from __future__ import annotations

import numpy as np

from rodforce.solver.jit import njit

_FREE, _EDGE_POS, _EDGE_NEG = 0, 2, 3  # batch_qp's face codes


def sparse_columns(basis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, coefs) (C, P, 2) of face bases (C, P, P) whose columns have at most two
    nonzero entries; row −1 marks an unused slot (a padded column has both unused)."""
    C, P, _ = basis.shape
    rows = np.full((C, P, 2), -1, dtype=np.int64)
    coefs = np.zeros((C, P, 2))
    for c in range(C):
        for a in range(P):
            nz = np.flatnonzero(basis[c, :, a])
            if len(nz) > 2:
                raise ValueError("a face basis column has more than two entries")
            rows[c, a, :len(nz)] = nz
            coefs[c, a, :len(nz)] = basis[c, nz, a]
    return rows, coefs


@njit()
def lu_solve(A, b, x) -> bool:  # pragma: no cover - compiled
    """x = A⁻¹ b by Gaussian elimination with partial pivoting (A, b overwritten); False
    when A is singular. Shared with :mod:`rodforce.solver.search.dual_jit`."""
    n = A.shape[0]
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(A[r, c]) > abs(A[p, c]):
                p = r
        if A[p, c] == 0.0:
            return False
        if p != c:
            for k in range(n):
                A[c, k], A[p, k] = A[p, k], A[c, k]
            b[c], b[p] = b[p], b[c]
        for r in range(c + 1, n):
            f = A[r, c] / A[c, c]
            for k in range(c, n):
                A[r, k] -= f * A[c, k]
            b[r] -= f * b[c]
    for i in range(n - 1, -1, -1):
        v = b[i]
        for k in range(i + 1, n):
            v -= A[i, k] * x[k]
        x[i] = v / A[i, i]
    return True


@njit(inline="always")
def quadratic_value(H, g, u) -> float:  # pragma: no cover - compiled
    """½ uᵀ H u − gᵀ u over the first len(u) entries. Shared with
    :mod:`rodforce.solver.search.dual_jit`."""
    P = len(u)
    val = 0.0
    for i in range(P):
        v = 0.0
        for j in range(P):
            v += H[i, j] * u[j]
        val += u[i] * (0.5 * v - g[i])
    return val


@njit()
def best_faces(Hl, gl, rows, coefs, padded, codes, sgn, K, d, mu,
               wedge):  # pragma: no cover - compiled
    """Per support (B,): the best feasible face's value, its solution u (B, P) and index
    (−1 where none is feasible). ``padded`` (C, P) marks padded columns; ``wedge``: check
    the 2D friction wedge and edges (``mu`` > 0)."""
    B, P, _ = Hl.shape
    C = rows.shape[0]
    best = np.full(B, np.inf)
    best_u = np.zeros((B, P))
    best_c = np.full(B, -1, dtype=np.int64)
    Hf, gf, sol, uf = np.empty((P, P)), np.empty(P), np.empty(P), np.empty(P)
    for s in range(B):
        H, g = Hl[s], gl[s]
        tr = 0.0
        for i in range(P):
            tr += H[i, i]
        ridge = 1e-13 * tr / P
        for c in range(C):
            for a in range(P):
                v = 0.0
                for p in range(2):
                    r = rows[c, a, p]
                    if r >= 0:
                        v += coefs[c, a, p] * g[r]
                gf[a] = v
                for b in range(P):
                    v = 0.0
                    for p in range(2):
                        r = rows[c, a, p]
                        if r < 0:
                            continue
                        for q in range(2):
                            t = rows[c, b, q]
                            if t >= 0:
                                v += coefs[c, a, p] * H[r, t] * coefs[c, b, q]
                    Hf[a, b] = v
                Hf[a, a] += ridge + (1.0 if padded[c, a] else 0.0)
            if not lu_solve(Hf, gf, sol):
                continue
            uf[:] = 0.0
            for a in range(P):
                for p in range(2):
                    r = rows[c, a, p]
                    if r >= 0:
                        uf[r] += coefs[c, a, p] * sol[a]
            big = 0.0
            for i in range(P):
                big = max(big, abs(uf[i]))
            tol = 1e-9 * (1.0 + big)
            ok = True
            for k in range(K):
                code = codes[c, k]
                u0, u1 = uf[k * d], uf[k * d + 1]
                if code == _FREE and sgn[c] * u0 < -tol:
                    ok = False
                if wedge:
                    if code == _FREE and mu * abs(u1) - abs(u0) < -tol:
                        ok = False
                    if code == _EDGE_POS and u1 < -tol:
                        ok = False
                    if code == _EDGE_NEG and u1 > tol:
                        ok = False
            if not ok:
                continue
            val = quadratic_value(H, g, uf)
            if val < best[s]:
                best[s] = val
                best_c[s] = c
                best_u[s, :] = uf
    return best, best_u, best_c

