"""Compiled kernels of a fit's re-linearization (numba): the design of a few forces
(:meth:`RodModel.design` in one pass) and the unit tangents of a shape.

The same arithmetic as the numpy version, operation for operation (the curvature
operator ``B_ik = λ_ik (b tᵢᵀ − (tᵢ·b) I) / EI_i`` with ``b = p̃_k − p_i``, then two
trapezoidal sums from the anchor, eq. 2 of :mod:`rodforce.solver.model.rod`), so the
same numbers: the tests compare the two. Written once into the design's own layout
(n, d, K, d) instead of numpy's (n, K, d, d) temporaries and a transposed copy.

Why compiled: a fit of fixed positions re-linearizes 5–20 times and builds the design
each time; for two forces on 532 nodes numpy's dozen passes over small arrays took
~0.5 ms a build against a few µs of arithmetic.
"""

from __future__ import annotations

import numpy as np

from rodforce.solver.jit import njit


@njit()
def design_nkd(s: np.ndarray, a: int, t: np.ndarray, p: np.ndarray, inv_ei: np.ndarray,
               pk: np.ndarray, sk: np.ndarray) -> np.ndarray:
    """``A`` as (n, d, K, d): rows node × coordinate, columns force × component.

    Parameters
    ----------
    s : (n,) node arclengths, mm; a : anchor node index
    t, p : (n, d) the linearization's unit tangents and points, mm
    inv_ei : (n,) 1 / (1000 EI), 1/(mN mm²)
    pk : (K, d) contact points on the linearization, mm; sk : (K,) their arclengths, mm
    """
    n, d = t.shape
    K = sk.shape[0]
    B = np.empty((n, K, d, d))
    for i in range(n):
        for k in range(K):
            w = (1.0 if s[i] > sk[k] else 0.0) * inv_ei[i]
            if d == 3:  # as numpy's einsum adds them, (0 + 2) + 1: the same bits
                tb = (t[i, 0] * (pk[k, 0] - p[i, 0]) + t[i, 2] * (pk[k, 2] - p[i, 2])
                      + t[i, 1] * (pk[k, 1] - p[i, 1]))
            else:
                tb = 0.0
                for c in range(d):
                    tb += t[i, c] * (pk[k, c] - p[i, c])
            for r in range(d):
                br = pk[k, r] - p[i, r]
                for c in range(d):
                    v = br * t[i, c]
                    if r == c:
                        v -= tb
                    B[i, k, r, c] = v * w
    # c1 = cumtrapz(B), c2 = cumtrapz(c1), both from 0 at node 0 (as rod.cumtrapz0).
    c1 = np.empty_like(B)
    c2 = np.empty_like(B)
    c1[0] = 0.0
    c2[0] = 0.0
    for i in range(1, n):
        h = 0.5 * (s[i] - s[i - 1])
        for k in range(K):
            for r in range(d):
                for c in range(d):
                    c1[i, k, r, c] = c1[i - 1, k, r, c] + h * (B[i, k, r, c] + B[i - 1, k, r, c])
                    c2[i, k, r, c] = c2[i - 1, k, r, c] + h * (c1[i, k, r, c]
                                                               + c1[i - 1, k, r, c])
    out = np.empty((n, d, K, d))
    for i in range(n):
        ds = s[i] - s[a]
        for k in range(K):
            for r in range(d):
                for c in range(d):
                    out[i, r, k, c] = (c2[i, k, r, c] - c2[a, k, r, c]) - c1[a, k, r, c] * ds
    return out


@njit(error_model="numpy")  # a zero step or a repeated point gives nan/inf, as numpy
def unit_tangents(points: np.ndarray, s: np.ndarray) -> np.ndarray:
    """:func:`rodforce.solver.model.preprocess.unit_tangents` (n ≥ 3 nodes): numpy's
    ``gradient(points, s, axis=0, edge_order=2)`` term for term (its uniform-spacing
    formulas where every step is equal, as numpy switches to them), then normalized."""
    n, d = points.shape
    dx = np.empty(n - 1)
    for i in range(n - 1):
        dx[i] = s[i + 1] - s[i]
    uniform = True
    for i in range(1, n - 1):
        if dx[i] != dx[0]:
            uniform = False
            break
    out = np.empty((n, d))
    for i in range(1, n - 1):
        if uniform:
            for c in range(d):
                out[i, c] = (points[i + 1, c] - points[i - 1, c]) / (2.0 * dx[0])
        else:
            dx1, dx2 = dx[i - 1], dx[i]
            a = -(dx2) / (dx1 * (dx1 + dx2))
            b = (dx2 - dx1) / (dx1 * dx2)
            cc = dx1 / (dx2 * (dx1 + dx2))
            for c in range(d):
                out[i, c] = a * points[i - 1, c] + b * points[i, c] + cc * points[i + 1, c]
    if uniform:
        a0, b0, c0 = -1.5 / dx[0], 2.0 / dx[0], -0.5 / dx[0]
        a1, b1, c1 = 0.5 / dx[0], -2.0 / dx[0], 1.5 / dx[0]
    else:
        dx1, dx2 = dx[0], dx[1]
        a0 = -(2.0 * dx1 + dx2) / (dx1 * (dx1 + dx2))
        b0 = (dx1 + dx2) / (dx1 * dx2)
        c0 = -dx1 / (dx2 * (dx1 + dx2))
        dx1, dx2 = dx[n - 3], dx[n - 2]
        a1 = (dx2) / (dx1 * (dx1 + dx2))
        b1 = -(dx2 + dx1) / (dx1 * dx2)
        c1 = (2.0 * dx2 + dx1) / (dx2 * (dx1 + dx2))
    for c in range(d):
        out[0, c] = a0 * points[0, c] + b0 * points[1, c] + c0 * points[2, c]
        out[n - 1, c] = a1 * points[n - 3, c] + b1 * points[n - 2, c] + c1 * points[n - 1, c]
    for i in range(n):
        sq = 0.0
        for c in range(d):
            sq += out[i, c] * out[i, c]
        norm = np.sqrt(sq)
        for c in range(d):
            out[i, c] = out[i, c] / norm
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel here in 2D and 3D."""
    for d in (2, 3):
        s = np.arange(4.0)
        design_nkd(s, 3, np.ones((4, d)), np.zeros((4, d)), np.ones(4), np.ones((1, d)),
                   np.ones(1))
        unit_tangents(np.ones((4, d)) * s[:, None], s)
