"""Friction-constrained least squares on many small supports at once (search scoring).

:func:`constrained_fits` gives, for a batch of supports of K contacts, the residual
(mm²) and forces of ``min ‖P⊥(A F − y)‖²`` under friction ``|F_t| ≤ μ ‖F_n‖`` and the
sliding rule, from the reduced Gram blocks of the supports' positions.

- 2D: :func:`rodforce.solver.fit.batch_qp.constrained_batch` (exact face enumeration).
- 3D: the friction set is the outside of a cone, with curved faces; ``constrained_batch``
  then falls back to one inner-cone QP per support (~2 ms each), too slow for an
  exchange search that scores hundreds of supports. Here the same inner cone is
  batched: with each force's normal direction u fixed, the set
  ``0 ≤ σ F_t ≤ μ (u·F)`` (w·F free, w = t × u) is a wedge times a line, whose faces
  (interior: all three components, checked against the true cone; ``F_t = 0``; the
  edge ``F_t = σ μ (u·F)``) are enumerated like the 2D ones. Every point of the wedge
  meets friction (‖F_n‖ ≥ u·F), so the value is that of a feasible force (an upper
  bound of the exact minimum); u is then re-aimed at the solution's normal part, a few
  passes (the fixed point of :func:`rodforce.solver.fit.support_fit.constrained_forces`). An
  interior optimum is exact at once.
"""

from __future__ import annotations

import itertools
from functools import lru_cache

import numpy as np

from rodforce.constraints.friction import FrictionCone, SlidingDirection
from rodforce.solver.fit.batch_qp import constrained_batch

PASSES = 2
"""Most passes of the 3D face enumeration, each with the normal directions re-aimed at
the last solution (from the normal-plane fit's; stops early once they settle). Two
passes came within 2.5e-5 (relative) of one constrained_forces QP per support on 480
random 3D supports, 15 times faster; three within 1e-5."""
_FREE, _NORMAL, _EDGE = 0, 1, 2


def constrained_fits(
    H4: np.ndarray, g2: np.ndarray, yy: float, tangents: np.ndarray, idx: np.ndarray,
    friction: FrictionCone, sliding: SlidingDirection,
) -> tuple[np.ndarray, np.ndarray]:
    """Constrained residuals (B,) mm² and forces (B, K, d) mN of supports ``idx`` (B, K).

    Parameters
    ----------
    H4 : (U, d, U, d) reduced Gram of U positions (mm²/mN²); g2 : (U, d) (mm²/mN);
    yy : residual of F = 0 (mm²); tangents : (U, d) unit tangents; idx : (B, K) int,
    indices into the U positions. ``inf`` where no feasible force exists.
    """
    idx = np.asarray(idx, dtype=int)
    B, K = idx.shape
    d = H4.shape[1]
    Hs = H4[idx[:, :, None], :, idx[:, None, :], :]  # (B, K, K, d, d)
    Hs = Hs.transpose(0, 1, 3, 2, 4).reshape(B, K * d, K * d)
    g = g2[idx].reshape(B, K * d)
    T = tangents[idx]
    mu = friction.mu
    if d == 2 or mu is None or mu == 0 or sliding.signs() == [0]:
        # 2D, or no curved face in 3D: constrained_batch is exact and never falls back.
        sol = constrained_batch(Hs, g, T, friction, sliding)
        return yy + 2.0 * sol.value, sol.x.reshape(B, K, d)
    return _wedge_fits(Hs, g, yy, T, float(mu), tuple(sliding.signs()))


def _frames(T: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Block-diagonal (B, 3K, 3K) of the frames [t, u, t × u] per force."""
    B, K, _ = T.shape
    W = np.cross(T, U)
    Q = np.zeros((B, 3 * K, 3 * K))
    for k in range(K):
        Q[:, 3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = np.stack([T[:, k], U[:, k], W[:, k]], -1)
    return Q


def _normal_dirs(F: np.ndarray, T: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Unit normal parts (B, K, 3) of F, keeping U where a force has none."""
    fn = F - np.einsum("bkd,bkd->bk", F, T)[..., None] * T
    nrm = np.linalg.norm(fn, axis=-1, keepdims=True)
    return np.where(nrm > 1e-9 * (1.0 + np.abs(F).max()), fn / np.maximum(nrm, 1e-300), U)


def _wedge_fits(Hs, g, yy, T, mu, signs):
    B, K, _ = T.shape
    seed = np.eye(3)[np.argmin(np.abs(T), axis=-1)]
    U = seed - np.einsum("bkd,bkd->bk", seed, T)[..., None] * T
    U /= np.linalg.norm(U, axis=-1, keepdims=True)
    # First normal directions: those of the normal-plane fit (F_t = 0 everywhere), as
    # constrained_forces starts; an arbitrary u would waste a pass.
    Q = _frames(T, U)
    keep = np.ones(3 * K, dtype=bool)
    keep[::3] = False
    Qn = Q[:, :, keep]  # (B, 3K, 2K): the normal planes
    Hn = Qn.transpose(0, 2, 1) @ Hs @ Qn
    ridge = 1e-13 * np.trace(Hn, axis1=1, axis2=2)[:, None, None] * np.eye(2 * K)
    Fn = (Qn @ np.linalg.solve(Hn + ridge, (Qn.transpose(0, 2, 1) @ g[..., None])))[..., 0]
    U = _normal_dirs(Fn.reshape(B, K, 3), T, U)
    basis, pad, codes, sgn = _wedge_template(K, mu, signs)
    for _ in range(PASSES):
        Q = _frames(T, U)
        Qt = Q.transpose(0, 2, 1)
        value, u = _solve(Qt @ Hs @ Q, (Qt @ g[..., None])[..., 0], basis, pad, codes, sgn, mu)
        F = (Q @ u[..., None])[..., 0].reshape(B, K, 3)
        U_new = _normal_dirs(F, T, U)
        if np.max(np.abs(U_new - U)) < 1e-6:
            break
        U = U_new
    return yy + 2.0 * value, F


def _solve(Hl, gl, basis, pad, codes, sgn, mu):
    """Best feasible face per support (local coordinates): values (B,), forces (B, P)."""
    B, P = gl.shape
    Hf = np.matmul(np.matmul(basis.transpose(0, 2, 1)[None], Hl[:, None]), basis[None])
    gf = np.matmul(basis.transpose(0, 2, 1)[None], gl[:, None, :, None])[..., 0]
    ridge = 1e-13 * np.trace(Hl, axis1=-2, axis2=-1) / P
    Hf += ridge[:, None, None, None] * np.eye(P) + pad[None]
    uf = np.matmul(basis[None], np.linalg.solve(Hf, gf[..., None]))[..., 0]  # (B, C, P)
    val = np.sum(uf * (0.5 * np.matmul(Hl[:, None], uf[..., None])[..., 0] - gl[:, None]), -1)
    u = uf.reshape(B, len(codes), -1, 3)
    tol = 1e-9 * (1.0 + np.max(np.abs(uf), axis=-1))[..., None]
    free = codes[None] == _FREE
    ft = sgn[None, :, None] * u[..., 0]
    feas = ~free | ((ft >= -tol) & (mu * np.hypot(u[..., 1], u[..., 2]) - ft >= -tol))
    feas &= (codes[None] != _EDGE) | (u[..., 1] >= -tol)
    val = np.where(np.all(feas, axis=-1), val, np.inf)
    c = np.argmin(val, axis=1)
    rows = np.arange(B)
    return val[rows, c], uf[rows, c]


@lru_cache(maxsize=16)
def _wedge_template(K: int, mu: float, signs: tuple[int, ...]):
    """Face bases (C, 3K, 3K) zero-padded, padding diagonals, codes (C, K), signs (C,)."""
    P = 3 * K
    bases, pads, codes, sgns = [], [], [], []
    for sign in signs:
        for combo in itertools.product((_FREE, _NORMAL, _EDGE), repeat=K):
            if all(c == _NORMAL for c in combo) and sign != signs[0]:
                continue  # F_t = 0 everywhere does not depend on the sign
            Bm, m = np.zeros((P, P)), 0
            for k, code in enumerate(combo):
                r = 3 * k
                cols = {_FREE: [(r, 1.0)], _NORMAL: [], _EDGE: []}[code]
                for row, v in cols:
                    Bm[row, m] = v
                    m += 1
                if code == _EDGE:  # F = a (σ μ t + u) + b w, a ≥ 0
                    Bm[r, m], Bm[r + 1, m] = sign * mu, 1.0
                    m += 1
                else:
                    Bm[r + 1, m] = 1.0
                    m += 1
                Bm[r + 2, m] = 1.0
                m += 1
            bases.append(Bm)
            pads.append(np.diag(np.r_[np.zeros(m), np.ones(P - m)]))
            codes.append(combo)
            sgns.append(sign)
    return np.stack(bases), np.stack(pads), np.array(codes), np.array(sgns, dtype=float)
