"""Compiled block-Schur enumeration of every support of 1, 2 or 3 candidates (numba).

The same algebra as :mod:`rodforce.solver.search.bounds`, written as loops over
candidates instead of whole-array passes: for blocks ``H_jk`` (d×d) and ``g_j`` (d,)

- ``red1[j] = g_jᵀ H_jj⁻¹ g_j``: the residual drop of candidate j alone;
- ``red2[k, j] = h_kᵀ S_k⁻¹ h_k`` with ``X = H_kj H_jj⁻¹``, ``S_k = H_kk − X H_jk``,
  ``h_k = g_k − X g_j``: the drop of adding k once j is in the fit;
- a triple (i, j, k): deflate every block by i (``H'_ab = H_ab − H_ai H_ii⁻¹ H_ib``,
  ``g'_a = g_a − H_ai H_ii⁻¹ g_i``), then the pair (j, k) on the deflated blocks:
  ``rss = yy − red1[i] − red1'[j] − red2'[k, j]``.

Pivots: a d×d block is inverted by the closed forms of ``bounds._sym_inverse`` and
trusted only when its Cholesky pivots all exceed ``PIVOT_TOL × ref`` (``ref``: the
largest undeflated diagonal entry of the candidate); otherwise its drop is +inf (the
support's bound is −inf: it is solved, never pruned on a rounding error).

Arrays: ``Hc[a, c, j, k]`` (d, d, M, M) = block (j, k) entry (a, c) (``Hb[j, k, a, c]``
in :func:`triple_values`); ``gc[a, j]`` (d, M);
``ref`` (M,); ``s_mm`` (M,) candidate arclengths, increasing. Residuals in mm².

Every kernel takes ``dim``, an empty array with ``d`` axes: numba compiles one version
per array rank, so ``d`` is a compile-time constant and the d×d loops are unrolled
(6× faster than ``d`` read from a shape at run time).

The small helpers are inlined at numba's level (``inline="always"``): as calls, every
array argument is reference-counted per call and the enumeration ran 2.5× slower. The
price is compile time, about 30 s for all three ranks on this 2-core machine, paid
once: the kernels are cached (``cache=True``, next to this file or in
``NUMBA_CACHE_DIR``), and :func:`warm_up` loads them in ~1.5 s.

Why compiled: the triple pass is O(M³ d³) small dense algebra (~450 000 triples on a
1 mm grid over 140 mm). As numpy passes over (d, d, m, m) temporaries per first
index it was 70 % of a three-force frame; as loops it touches each number once.
"""

from __future__ import annotations

import numpy as np

from rodforce.solver.jit import njit


def dim_tag(d: int) -> np.ndarray:
    """The ``dim`` argument of the kernels for dimension ``d`` (an empty array of rank d)."""
    return np.empty((0,) * d)


@njit(inline="always")
def _inverse(S: np.ndarray, tol: float, out: np.ndarray, dim: np.ndarray) -> bool:
    """Closed-form inverse of the symmetric d×d ``S`` (d ≤ 3) into ``out``; False (and a
    zero ``out``) when a Cholesky pivot is ≤ ``tol`` (``tol``: PIVOT_TOL × ref)."""
    d = dim.ndim
    if d == 1:
        if S[0, 0] > tol:
            out[0, 0] = 1.0 / S[0, 0]
            return True
        out[0, 0] = 0.0
        return False
    a, b = S[0, 0], S[0, 1]
    safe_a = a if a > tol else 1.0
    if d == 2:
        c = S[1, 1]
        det = a * c - b * b
        if a > tol and det > tol * safe_a:
            inv = 1.0 / det
            out[0, 0] = c * inv
            out[1, 1] = a * inv
            out[0, 1] = -b * inv
            out[1, 0] = -b * inv
            return True
        out[:, :] = 0.0
        return False
    c = S[0, 2]
    e, f, i = S[1, 1], S[1, 2], S[2, 2]
    A, B, C = e * i - f * f, c * f - b * i, b * f - c * e
    det = a * A + b * B + c * C
    m2 = a * e - b * b
    if a > tol and m2 > tol * safe_a and det > tol * (m2 if m2 > 0 else 1.0):
        inv = 1.0 / det
        out[0, 0], out[0, 1], out[0, 2] = A * inv, B * inv, C * inv
        out[1, 1], out[1, 2] = (a * i - c * c) * inv, (b * c - a * f) * inv
        out[2, 2] = m2 * inv
        out[1, 0], out[2, 0], out[2, 1] = out[0, 1], out[0, 2], out[1, 2]
        return True
    out[:, :] = 0.0
    return False


@njit(inline="always")
def _quad(W: np.ndarray, h: np.ndarray, dim: np.ndarray) -> float:
    """``hᵀ W h`` for symmetric W (d, d)."""
    d = dim.ndim
    q = 0.0
    for a in range(d):
        q += W[a, a] * h[a] * h[a]
        for c in range(a + 1, d):
            q += 2.0 * W[a, c] * h[a] * h[c]
    return q


@njit(inline="always")
def _singles(Hc, gc, ref, pivot_tol, dim):  # pragma: no cover - compiled
    """``red1`` (M,) and the inverse diagonal blocks ``Winv`` (M, d, d) (zero where not
    positive definite)."""
    d = dim.ndim
    M = gc.shape[1]
    red1 = np.empty(M)
    Winv = np.zeros((M, d, d))
    blk = np.empty((d, d))
    for j in range(M):
        for a in range(d):
            for c in range(d):
                blk[a, c] = Hc[a, c, j, j]
        if _inverse(blk, pivot_tol * ref[j], Winv[j], dim):
            red1[j] = _quad(Winv[j], gc[:, j], dim)
        else:
            red1[j] = np.inf
    return red1, Winv


@njit(inline="always")
def _second(Hkj, Hkk, Wj, gk, gj, tol, X, S, Si, h, dim) -> float:
    """The drop of adding k once j is in: ``hᵀ S⁻¹ h`` (≥ 0), +inf when S is not
    numerically positive definite. Work arrays X, S, Si (d, d) and h (d,)."""
    d = dim.ndim
    for a in range(d):
        for c in range(d):
            v = 0.0
            for b in range(d):
                v += Hkj[a, b] * Wj[b, c]
            X[a, c] = v
    for a in range(d):
        v = gk[a]
        for b in range(d):
            v -= X[a, b] * gj[b]
        h[a] = v
        for c in range(a, d):
            v = Hkk[a, c] - X[a, 0] * Hkj[c, 0]
            for b in range(1, d):
                v -= X[a, b] * Hkj[c, b]
            S[a, c] = v
            S[c, a] = v
    if not _inverse(S, tol, Si, dim):
        return np.inf
    return max(_quad(Si, h, dim), 0.0)


@njit()
def pair_drops(Hc, gc, ref, s_mm, min_spacing, pivot_tol, dim):  # pragma: no cover - compiled
    """``red1`` (M,), and ``red2[k, j]`` (M, M) for every k at least ``min_spacing`` after
    j (``s_k − s_j ≥ min_spacing``; NaN elsewhere, never read)."""
    d = dim.ndim
    M = gc.shape[1]
    red1, Winv = _singles(Hc, gc, ref, pivot_tol, dim)
    red2 = np.full((M, M), np.nan)
    X = np.empty((d, d))
    S = np.empty((d, d))
    Si = np.empty((d, d))
    h = np.empty(d)
    Hkj = np.empty((d, d))
    Hkk = np.empty((d, d))
    for j in range(M):
        for k in range(j + 1, M):
            if not (s_mm[k] - s_mm[j] >= min_spacing):
                continue
            for a in range(d):
                for c in range(d):
                    Hkj[a, c] = Hc[a, c, k, j]
                    Hkk[a, c] = Hc[a, c, k, k]
            red2[k, j] = _second(Hkj, Hkk, Winv[j], gc[:, k], gc[:, j],
                                 pivot_tol * ref[k], X, S, Si, h, dim)
    return red1, red2


@njit()
def count_triples(first, s_mm, min_spacing, i0, i1):  # pragma: no cover - compiled
    """Number of triples (i, j, k), i in [i0, i1), j ≥ first[i], k after j by
    ``min_spacing``: the rows :func:`triple_values` writes."""
    M = len(s_mm)
    n = 0
    for i in range(i0, i1):
        for j in range(first[i], M):
            for k in range(j + 1, M):
                if s_mm[k] - s_mm[j] >= min_spacing:
                    n += 1
    return n


@njit()
def triple_values(Hb, gc, ref, red1, yy, first, s_mm, min_spacing, pivot_tol,
                  i0, i1, dim, sup, val, n):  # pragma: no cover - compiled
    """Residuals of every triple with first index in [i0, i1), written from row ``n`` of
    ``sup`` (N, 3) and ``val`` (N,) in the order (i, then j, then k ascending); returns
    the next free row. A residual that is NaN (inf − inf from unbounded drops) is
    written as −inf: no bound.

    ``Hb[j, k]`` (M, M, d, d) is block (j, k) (``Hb[j, k] = Hb[k, j]ᵀ``): the inner
    loop over k reads ``Hb[j, k]`` contiguously.
    """
    d = dim.ndim
    M = gc.shape[1]
    Wi = np.empty((d, d))
    Xi = np.empty((M, d, d))  # H_ji H_ii⁻¹ for j ≥ lo
    gi = np.empty((M, d))  # deflated g
    Hjj = np.empty((M, d, d))  # deflated diagonal blocks
    Wj = np.empty((M, d, d))
    r1 = np.empty(M)
    X = np.empty((d, d))
    S = np.empty((d, d))
    Si = np.empty((d, d))
    h = np.empty(d)
    Hkj = np.empty((d, d))
    P = np.empty((d, d))
    for i in range(i0, i1):
        lo = first[i]
        if M - lo < 2:
            continue
        _inverse(Hb[i, i], pivot_tol * ref[i], Wi, dim)  # zero when singular: red1[i] is inf
        for j in range(lo, M):
            for a in range(d):
                for c in range(d):
                    v = 0.0
                    for b in range(d):
                        v += Hb[j, i, a, b] * Wi[b, c]
                    Xi[j, a, c] = v
            for a in range(d):
                v = gc[a, j]
                for b in range(d):
                    v -= Xi[j, a, b] * gc[b, i]
                gi[j, a] = v
                for c in range(d):
                    v = Hb[j, j, a, c]
                    for b in range(d):
                        v -= Xi[j, a, b] * Hb[i, j, b, c]
                    Hjj[j, a, c] = v
            if _inverse(Hjj[j], pivot_tol * ref[j], Wj[j], dim):
                r1[j] = _quad(Wj[j], gi[j], dim)
            else:
                r1[j] = np.inf
        base_i = yy - red1[i]
        for j in range(lo, M):
            base = base_i - r1[j]
            P[:, :] = Hb[i, j]
            for k in range(j + 1, M):
                if not (s_mm[k] - s_mm[j] >= min_spacing):
                    continue
                for a in range(d):
                    for c in range(d):
                        v = Hb[j, k, c, a]  # block (k, j), entry (a, c)
                        for b in range(d):
                            v -= Xi[k, a, b] * P[b, c]
                        Hkj[a, c] = v
                r2 = _second(Hkj, Hjj[k], Wj[j], gi[k], gi[j], pivot_tol * ref[k],
                             X, S, Si, h, dim)
                sup[n, 0], sup[n, 1], sup[n, 2] = i, j, k
                v = base - r2
                val[n] = v if v == v else -np.inf
                n += 1
    return n


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel for d = 1, 2, 3 on a tiny
    system, so that no request pays for it (a service calls this while warming up)."""
    M = 6
    s = np.arange(M, dtype=float)
    first = np.arange(1, M + 1, dtype=np.int64)
    for d in (1, 2, 3):
        dim = dim_tag(d)
        H = np.eye(M * d)
        Hc = np.ascontiguousarray(H.reshape(M, d, M, d).transpose(1, 3, 0, 2))
        Hb = np.ascontiguousarray(H.reshape(M, d, M, d).transpose(0, 2, 1, 3))
        gc = np.ones((d, M))
        ref = np.ones(M)
        red1, _ = pair_drops(Hc, gc, ref, s, 1.0, 1e-8, dim)
        n = count_triples(first, s, 1.0, 0, M)
        triple_values(Hb, gc, ref, red1, 1.0, first, s, 1.0, 1e-8, 0, M, dim,
                      np.empty((n, 3), dtype=np.int32), np.empty(n), 0)
