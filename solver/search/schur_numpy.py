"""The block-Schur enumeration of :mod:`rodforce.solver.search.schur_jit` as numpy passes.

The same algebra over (d, d, m, m) "structure of arrays" temporaries, one pass per first
index of the triples (~3× slower). It runs where numba has no writable place for its
compile cache (:mod:`rodforce.solver.jit`): compiling there would cost every process a
minute before it can serve, and these passes need no compiling. The tests run both.
"""

from __future__ import annotations

import numpy as np

PIVOT_TOL = 1e-8  # bounds.PIVOT_TOL (not imported: bounds imports this module)


def _sym_inverse(S: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of symmetric d×d blocks stored as S[a, c, ...] (d ≤ 3), and the mask of
    blocks whose Cholesky pivots all exceed ``PIVOT_TOL × ref`` (``ref``: the scale of
    the undeflated diagonal). Below it, rounding in S (≈ 1e-16 of ref) could flip the
    value; those blocks get a zero inverse and the caller an unbounded bound."""
    d = S.shape[0]
    tol = PIVOT_TOL * ref
    out = np.empty_like(S)
    if d == 1:
        ok = S[0, 0] > tol
        out[0, 0] = np.where(ok, 1.0 / np.where(ok, S[0, 0], 1.0), 0.0)
        return out, ok
    a, b, c = S[0, 0], S[0, 1], S[1, 1]
    safe_a = np.where(a > tol, a, 1.0)
    if d == 2:
        det = a * c - b * b
        ok = (a > tol) & (det > tol * safe_a)
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        out[0, 0], out[1, 1] = c * inv, a * inv
        out[0, 1] = out[1, 0] = -b * inv
        return out, ok
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    e, f, i = S[1, 1], S[1, 2], S[2, 2]
    A, B, C = e * i - f * f, c * f - b * i, b * f - c * e
    det = a * A + b * B + c * C
    m2 = a * e - b * b
    ok = (a > tol) & (m2 > tol * safe_a) & (det > tol * np.where(m2 > 0, m2, 1.0))
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    out[0, 0], out[0, 1], out[0, 2] = A * inv, B * inv, C * inv
    out[1, 1], out[1, 2] = (a * i - c * c) * inv, (b * c - a * f) * inv
    out[2, 2] = m2 * inv
    out[1, 0], out[2, 0], out[2, 1] = out[0, 1], out[0, 2], out[1, 2]
    return out, ok


def _quad(W: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``hᵀ W h`` for symmetric W[a, c, ...] and h[a, ...]."""
    d = h.shape[0]
    q = np.zeros(np.broadcast_shapes(W.shape[2:], h.shape[1:]))
    for a in range(d):
        q += W[a, a] * h[a] * h[a]
        for c in range(a + 1, d):
            q += 2.0 * W[a, c] * h[a] * h[c]
    return q


def _first_and_second(
    Hc: np.ndarray, gc: np.ndarray, ref: np.ndarray
) -> tuple[np.ndarray, ...]:
    """For blocks Hc[a, c, j, k] (m candidates) and gc[a, j]:

    ``red1[j]`` = ``g_jᵀ H_jj⁻¹ g_j`` (residual drop of candidate j alone),
    ``red2[k, j]`` = residual drop of adding k once j is in the fit,
    ``X[a, c, k, j]`` = ``(H_kj H_jj⁻¹)[a, c]`` (kept to deflate by j).
    ``ref`` (m,) is the largest undeflated diagonal entry of each candidate.
    """
    d, m = gc.shape
    idx = np.arange(m)
    Hd = Hc[:, :, idx, idx]  # (d, d, m) diagonal blocks
    W, ok1 = _sym_inverse(Hd, ref)
    # A block that is not positive definite has an unbounded relaxation: its bound is
    # -inf (an infinite residual drop), never a finite guess.
    red1 = np.where(ok1, _quad(W, gc), np.inf)
    X = np.zeros((d, d, m, m))
    for a in range(d):
        for c in range(d):
            for b in range(d):
                X[a, c] += Hc[a, b] * W[b, c][None, :]
    S = np.empty((d, d, m, m))
    h = np.empty((d, m, m))
    for a in range(d):
        h[a] = gc[a][:, None]
        for b in range(d):
            h[a] -= X[a, b] * gc[b][None, :]
        for c in range(a, d):
            v = Hd[a, c][:, None] - X[a, 0] * Hc[c, 0]
            for b in range(1, d):
                v -= X[a, b] * Hc[c, b]
            S[a, c] = v
            S[c, a] = v
    Si, ok2 = _sym_inverse(S, ref[:, None])
    red2 = np.where(ok2, np.maximum(_quad(Si, h), 0.0), np.inf)
    return red1, red2, X


def pairs_and_triples(Hc: np.ndarray, gc: np.ndarray, ref: np.ndarray, yy: float,
                      s_mm: np.ndarray, spacing: float, first: np.ndarray, want3: bool,
                      expired=None):
    """``red1`` (M,), ``red2`` (M, M) and, with ``want3``, every triple's residual in
    schur_jit's order: ``(red1, red2, sup (N, 3), val (N,), complete)``; ``spacing`` and
    ``first`` as :func:`rodforce.solver.search.bounds.enumerate_unconstrained` sets them."""
    d, M = gc.shape
    red1, red2, X = _first_and_second(Hc, gc, ref)
    if not want3:
        return red1, red2, None, None, True
    ok = np.triu((s_mm[None, :] - s_mm[:, None]) >= spacing, 1)  # [j, k]: k after j
    sup, val, complete = [], [], True
    for i0 in range(M):
        lo = int(first[i0])
        if M - lo < 2 or not np.any(ok[lo:, lo:]):
            continue
        if expired is not None and expired():
            complete = False
            break
        Xi = X[:, :, lo:, i0]  # (H_ji H_ii⁻¹), j ≥ lo
        Hi = np.array(Hc[:, :, lo:, lo:])
        gi = np.array(gc[:, lo:])
        for a in range(d):
            for b in range(d):
                gi[a] -= Xi[a, b] * gc[b, i0]
                for c in range(d):
                    Hi[a, c] -= Xi[a, b][:, None] * Hc[b, c, i0, lo:][None, :]
        r1, r2, _ = _first_and_second(Hi, gi, ref[lo:])
        jj, kk = np.nonzero(ok[lo:, lo:])
        base = yy - red1[i0] - r1
        sup.append(np.stack([np.full(len(jj), i0), jj + lo, kk + lo], 1))
        v = base[jj] - r2[kk, jj]
        val.append(np.where(np.isnan(v), -np.inf, v))
    sup3 = np.concatenate(sup).astype(np.int32) if sup else np.zeros((0, 3), np.int32)
    val3 = np.concatenate(val) if val else np.zeros(0)
    return red1, red2, sup3, val3, complete
