"""Exact constrained least squares on a batch of small supports (friction, sliding).

For a support of K contacts the objective is ``½ xᵀ H x − gᵀ x`` on the stacked forces
``x`` (K*d,) mN, with H, g the support's sub-Gram (``rss = yy + 2·objective``). The
feasible set of one force is a union of closed cones: in 2D, for a sliding sign σ,
``0 ≤ σ F_t ≤ μ |F_n|`` — two wedges, one per side of the wire. Its relatively open
faces are the wedges' interiors, their edge rays ``F = a (±n + σ μ t)`` and the line
``F_t = 0``. The optimum lies in the relative interior of one product of faces and
is there the unconstrained least-squares solution on that face's span, so

    min over face combinations whose least-squares solution is feasible

is the exact constrained minimum. ``F = 0`` needs no face of its own: it lies on the
line ``F_t = 0``, which is always feasible and can only do better. The enumeration is
vectorized over supports and combinations (4^K per sign in 2D; batched solves of at
most 6×6). In 3D the friction set (outside a cone) has curved faces: the same
enumeration over the sliding half-spaces (faces "free" and ``F_t = 0``) is exact
when its solution meets friction, and otherwise
:func:`rodforce.solver.fit.support_fit.constrained_forces` (inner cones, iterated) gives a
feasible point whose optimality is not proven (``exact = False``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from rodforce.constraints.friction import FrictionCone, SlidingDirection
from rodforce.solver import jit
from rodforce.solver.fit import faces_jit
from rodforce.solver.fit.support_fit import constrained_forces


def block_frames(tangents: np.ndarray) -> np.ndarray:
    """Block-diagonal (B, K*d, K*d) of the contacts' local frames."""
    B, K, d = tangents.shape
    frames = local_frames(tangents)
    Q = np.zeros((B, K * d, K * d))
    for k in range(K):
        Q[:, k * d : (k + 1) * d, k * d : (k + 1) * d] = frames[:, k]
    return Q


# -- exact constrained solves on a batch of supports ----------------------------------
_FREE, _NORMAL, _EDGE_POS, _EDGE_NEG = 0, 1, 2, 3


def _states(d: int, mu: float | None, sign: int, relax_friction: bool) -> tuple[int, ...]:
    if sign == 0 or mu == 0:
        return (_NORMAL,)
    if mu is None or relax_friction or d == 3:
        return (_FREE, _NORMAL)
    return (_FREE, _NORMAL, _EDGE_POS, _EDGE_NEG)


@lru_cache(maxsize=64)
def _face_template(
    K: int, d: int, mu_kind: str, signs: tuple[int, ...], relax: bool
) -> tuple[np.ndarray, ...]:
    """The μ-free structure of :func:`_face_groups`: ``basis = B0 + μ B1`` (C, P, P),
    the padding diagonal (C, P, P), codes (C, K), sign (C,); P = K*d."""
    mu_rep = {"none": None, "zero": 0.0, "positive": 1.0}[mu_kind]
    P = K * d
    B0s, B1s, pads, codes, signs_out = [], [], [], [], []
    normal_done = False
    for sign in signs:
        for combo in itertools.product(_states(d, mu_rep, sign, relax), repeat=K):
            if all(c == _NORMAL for c in combo):
                if normal_done:  # the F_t = 0 face does not depend on the sign
                    continue
                normal_done = True
            B0, B1, m = np.zeros((P, P)), np.zeros((P, P)), 0
            for k, code in enumerate(combo):
                r = k * d
                if code == _FREE:
                    for j in range(d):
                        B0[r + j, m] = 1.0
                        m += 1
                elif code == _NORMAL:
                    for j in range(1, d):
                        B0[r + j, m] = 1.0
                        m += 1
                else:  # an edge ray of the wedge: F = a (σ μ t ± n), a ≥ 0
                    B1[r, m] = float(sign)
                    B0[r + 1, m] = 1.0 if code == _EDGE_POS else -1.0
                    m += 1
            B0s.append(B0)
            B1s.append(B1)
            pads.append(np.diag(np.r_[np.zeros(m), np.ones(P - m)]))
            codes.append(combo)
            signs_out.append(sign)
    return (np.stack(B0s), np.stack(B1s), np.stack(pads), np.array(codes),
            np.array(signs_out, dtype=float))


def _face_groups(
    K: int, d: int, mu: float | None, signs: tuple[int, ...], relax: bool
) -> list[tuple]:
    """Face combinations over the sliding signs, in one group padded to K*d columns
    (a handful of numpy calls per batch instead of one set per face dimension: the
    overhead dominates for the single supports of the polish): (basis (C, K*d, K*d)
    with zero columns for the padding, its transpose, the padding as a diagonal to add
    to the face Gram, codes (C, K), sign (C,))."""
    kind = "none" if mu is None else ("zero" if mu == 0 else "positive")
    B0, B1, pad, codes, sgn = _face_template(K, d, kind, signs, relax)
    basis = B0 + (mu or 0.0) * B1
    return [(basis, np.ascontiguousarray(basis.transpose(0, 2, 1)), pad, codes, sgn)]


def local_frames(tangents: np.ndarray) -> np.ndarray:
    """Orthonormal frames (..., d, d) with columns [t, n] (2D, n = R(+90°) t) or
    [t, n1, n2] (3D)."""
    t = tangents
    if t.shape[-1] == 2:
        n = np.stack([-t[..., 1], t[..., 0]], -1)
        return np.stack([t, n], -1)
    seed = np.eye(3)[np.argmin(np.abs(t), axis=-1)]
    n1 = seed - np.sum(seed * t, -1, keepdims=True) * t
    n1 /= np.linalg.norm(n1, axis=-1, keepdims=True)
    return np.stack([t, n1, np.cross(t, n1)], -1)


@dataclass
class BatchSolution:
    """Per support: ``value`` = min ½xᵀHx − gᵀx (rss = yy + 2 value), stacked forces
    ``x`` (B, K*d) mN, and ``exact`` (False: a feasible point whose optimality is not
    proven; ``lower`` then holds a valid lower bound of the value)."""

    value: np.ndarray
    lower: np.ndarray
    x: np.ndarray
    exact: np.ndarray
    face: np.ndarray  # (B, K*d, K*d): columns span the optimum's face (zero-padded)


COMPILED_FROM = 16
"""Batches of at least this many supports go to the compiled enumeration
(:mod:`rodforce.solver.fit.faces_jit`); smaller ones (the polish's single supports,
whose answers are the reply's) keep the numpy path."""


@lru_cache(maxsize=64)
def _compiled_faces(K: int, d: int, mu: float | None, signs: tuple[int, ...], relax: bool
                    ) -> tuple[np.ndarray, ...]:
    """The face template as :func:`rodforce.solver.fit.faces_jit.best_faces` takes it:
    (basis, rows, coefs, padded, codes, sgn)."""
    basis, _, pad, codes, sgn = _face_groups(K, d, mu, signs, relax)[0]
    rows, coefs = faces_jit.sparse_columns(basis)
    padded = np.einsum("caa->ca", pad) == 1.0
    return basis, rows, coefs, padded, np.ascontiguousarray(codes, dtype=np.int64), sgn


def solve_faces(Hl, gl, K, d, mu, signs, relax):
    """Best feasible face per support (local coordinates): (value, u, face basis)."""
    B = len(gl)
    if B >= COMPILED_FROM and jit.CACHED:
        basis, rows, coefs, padded, codes, sgn = _compiled_faces(K, d, mu, tuple(signs),
                                                                 relax)
        wedge = mu is not None and not relax and d == 2
        best, best_u, best_c = faces_jit.best_faces(
            np.ascontiguousarray(Hl), np.ascontiguousarray(gl), rows, coefs, padded, codes,
            sgn, K, d, float(mu or 0.0), wedge)
        face = np.where((best_c >= 0)[:, None, None], basis[np.maximum(best_c, 0)], 0.0)
        return best, best_u, face
    best = np.full(B, np.inf)
    best_u = np.zeros((B, K * d))
    best_face = np.zeros((B, K * d, K * d))
    rows = np.arange(B)
    for basis, basis_t, pad, codes, sgn in _face_groups(K, d, mu, tuple(signs), relax):
        m = basis.shape[-1]
        Hf = np.matmul(np.matmul(basis_t[None], Hl[:, None]), basis[None])  # (B, C, m, m)
        gf = np.matmul(basis_t[None], gl[:, None, :, None])[..., 0]  # (B, C, m)
        ridge = 1e-13 * np.trace(Hl, axis1=-2, axis2=-1) / m
        Hf += ridge[:, None, None, None] * np.eye(m) + pad[None]
        sol = np.linalg.solve(Hf, gf[..., None])
        uf = np.matmul(basis[None], sol)[..., 0]  # (B, C, K*d)
        # The achieved objective of the face solution (not −½ gᵀH⁻¹g), so that an
        # ill-conditioned face can only over-, never under-state its value.
        Hu = np.matmul(Hl[:, None], uf[..., None])[..., 0]
        val = np.sum(uf * (0.5 * Hu - gl[:, None, :]), axis=-1)
        u = uf.reshape(B, len(codes), K, d)
        ft = sgn[None, :, None] * u[..., 0]
        tol = 1e-9 * (1.0 + np.max(np.abs(uf), axis=-1))[..., None]
        free = codes[None] == _FREE
        feas = ~free | (ft >= -tol)
        if mu is not None and not relax and d == 2:
            feas &= ~free | (mu * np.abs(u[..., 1]) - np.abs(u[..., 0]) >= -tol)
            feas &= (codes[None] != _EDGE_POS) | (u[..., 1] >= -tol)
            feas &= (codes[None] != _EDGE_NEG) | (u[..., 1] <= tol)
        val = np.where(np.all(feas, axis=-1), val, np.inf)
        c = np.argmin(val, axis=1)
        v = val[rows, c]
        better = v < best
        if np.any(better):
            best = np.where(better, v, best)
            best_u[better] = uf[better, c[better]]
            best_face[better] = basis[c[better]]
    return best, best_u, best_face


def constrained_batch(
    Hs: np.ndarray,
    gs: np.ndarray,
    tangents: np.ndarray,
    friction: FrictionCone,
    sliding: SlidingDirection,
    cutoff: float = np.inf,
    slack: float = 0.0,
) -> BatchSolution:
    """Constrained minima of a batch of supports.

    Parameters
    ----------
    Hs : (B, K*d, K*d) sub-Grams; gs : (B, K*d); tangents : (B, K, d) unit tangents.
    cutoff, slack : float
        Objective value (½xᵀHx − gᵀx) that no support needs to beat, and a tolerance: a
        3D support whose relaxed optimum (a lower bound of its value) is at least
        ``slack`` above it, or above a value already achieved in the batch, is not
        iterated (its ``value`` is +inf, ``lower`` the relaxed optimum: it could not
        be the best). The iterated supports are taken in increasing order of their
        relaxed optimum, so each achieved value prunes the ones after it.
    """
    B, K, d = tangents.shape
    Q = block_frames(tangents)
    Qt = Q.transpose(0, 2, 1)
    Hl = Qt @ Hs @ Q
    gl = (Qt @ gs[..., None])[..., 0]
    mu, signs = friction.mu, sliding.signs()
    relax = d == 3 and mu is not None and mu > 0
    value, u, face = solve_faces(Hl, gl, K, d, mu, signs, relax)
    x = (Q @ u[..., None])[..., 0]
    face = Q @ face
    lower = value.copy()
    exact = np.isfinite(value)
    if relax:
        F = x.reshape(B, K, d)
        met = np.array([friction.feasible(F[b], tangents[b],
                                          tol_mN=1e-7 * (1 + np.abs(F[b]).max()))
                        for b in range(B)], dtype=bool)
        cut = min(cutoff, float(np.min(value[met], initial=np.inf)))
        for b in np.flatnonzero(~met)[np.argsort(value[~met], kind="stable")]:
            face[b] = np.eye(K * d)
            if np.isfinite(value[b]) and value[b] >= cut + slack:  # never the best
                value[b] = np.inf
                continue
            exact[b] = False
            qp = constrained_forces(Hs[b], gs[b], tangents[b], friction, sliding, F[b])
            if qp is None:
                value[b] = np.inf
                continue
            value[b], x[b] = qp.objective, qp.x
            cut = min(cut, value[b])
    return BatchSolution(value, lower, x, exact, face)
