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
def einsum_dot3(u0, u1, u2, v0, v1, v2):
    """A 3-vector dot product as numpy's einsum adds it, (0 + 2) + 1: the same bits."""
    return u0 * v0 + u2 * v2 + u1 * v1


@njit()
def _cumulate_twice(f: np.ndarray, s: np.ndarray, a: int) -> np.ndarray:
    """:func:`rodforce.solver.model.rod.double_integral` of ``f`` (n, m), the same
    operations in the same order."""
    n, m = f.shape
    c1 = np.empty((n, m))
    c2 = np.empty((n, m))
    c1[0] = 0.0
    c2[0] = 0.0
    for i in range(1, n):
        h = 0.5 * (s[i] - s[i - 1])
        for j in range(m):
            c1[i, j] = c1[i - 1, j] + h * (f[i, j] + f[i - 1, j])
            c2[i, j] = c2[i - 1, j] + h * (c1[i, j] + c1[i - 1, j])
    out = np.empty((n, m))
    for i in range(n):
        ds = s[i] - s[a]
        for j in range(m):
            out[i, j] = (c2[i, j] - c2[a, j]) - c1[a, j] * ds
    return out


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
            if d == 3:
                tb = einsum_dot3(t[i, 0], t[i, 1], t[i, 2], pk[k, 0] - p[i, 0],
                                 pk[k, 1] - p[i, 1], pk[k, 2] - p[i, 2])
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
    P = _cumulate_twice(B.reshape(n, K * d * d), s, a).reshape(n, K, d, d)
    out = np.empty((n, d, K, d))
    for i in range(n):
        for k in range(K):
            for r in range(d):
                for c in range(d):
                    out[i, r, k, c] = P[i, k, r, c]
    return out


@njit()
def position_jacobian_ndk(s: np.ndarray, a: int, t: np.ndarray, inv_ei: np.ndarray,
                          tk: np.ndarray, sk: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """:meth:`RodModel.position_jacobian_s` as (n, d, K): ``p''_i`` per unit move of
    force k along the shape, ``(t̃_k (t_i·F_k) − F_k (t_i·t̃_k)) λ_ik / EI_i``,
    integrated twice from the anchor.

    Parameters
    ----------
    t : (n, d) the linearization's unit tangents; tk : (K, d) those at the contacts
    sk : (K,) contact arclengths, mm; forces : (K, d) mN; s, a, inv_ei as
    :func:`design_nkd`
    """
    n, d = t.shape
    K = sk.shape[0]
    dpp = np.empty((n, K * d))
    for i in range(n):
        for k in range(K):
            if d == 3:
                tF = einsum_dot3(t[i, 0], t[i, 1], t[i, 2], forces[k, 0], forces[k, 1],
                                 forces[k, 2])
                tt = einsum_dot3(t[i, 0], t[i, 1], t[i, 2], tk[k, 0], tk[k, 1], tk[k, 2])
            else:
                tF = 0.0
                tt = 0.0
                for c in range(d):
                    tF += t[i, c] * forces[k, c]
                    tt += t[i, c] * tk[k, c]
            w = (1.0 if s[i] > sk[k] else 0.0) * inv_ei[i]
            for c in range(d):
                dpp[i, k * d + c] = (tk[k, c] * tF - forces[k, c] * tt) * w
    J = _cumulate_twice(dpp, s, a)
    out = np.empty((n, d, K))
    for i in range(n):
        for k in range(K):
            for c in range(d):
                out[i, c, k] = J[i, k * d + c]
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
        position_jacobian_ndk(s, 3, np.ones((4, d)), np.ones(4), np.ones((1, d)), np.ones(1),
                              np.ones((1, d)))
