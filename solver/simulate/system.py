"""Collocated rod equations for :mod:`rodforce.solver.simulate.rod`: residual and analytic Jacobian.

Unknowns are tangent angles (2D) or tangent vectors and, for a pre-shaped rod, the
Bishop director d1 (3D) at the Chebyshev nodes of a :class:`~rodforce.solver.simulate.core.Grid`.
The equations are the rod's kinematics in integral form from the clamped base, with the
internal moment given in closed form by the equilibrium of the distal part:

    m_j = Σ_{k: s̃_k < s_j} (p_j − p̃_k) × F_k,   p = p_L − Q t.

Every load acts at a domain end (a node), so the kink it puts in the moment is exact.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rodforce.solver.simulate.core import MN_PER_N, Grid

# ---------------------------------------------------------------------------- loads


@dataclass(frozen=True)
class LoadSpec:
    """A validated load for the core: dead (fixed ``vec``) or contact (follower)."""

    s: float
    dead: bool
    vec: np.ndarray  # dead: global force (dim,) mN; contact 3D: normal hint (3,)
    fn: float = 0.0  # contact normal part, mN
    ft: float = 0.0  # contact tangential part, mN


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def _skew(v: np.ndarray) -> np.ndarray:
    """``[v]×`` with ``[v]× u = v × u``; v (..., 3) -> (..., 3, 3)."""
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], -1),
            np.stack([v[..., 2], z, -v[..., 0]], -1),
            np.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def contact_force_3d(ld: LoadSpec, t: np.ndarray, lam: float) -> np.ndarray:
    """Contact force (3,) for tangent ``t``: normal part along the hint projected ⊥ t."""
    u = ld.vec - np.sum(ld.vec * t) * t
    nu = u / np.sqrt(np.sum(u * u))  # sqrt, not abs: keeps the complex step analytic
    return lam * (ld.fn * nu + ld.ft * t)


# ---------------------------------------------------------------------------- systems


class RodSystem:
    """Residual ``G(x, λ)`` and Jacobian of the collocated rod equations.

    2D: ``x = θ`` (N,), tangent angle; ``G = θ − θ_L + Q κ`` with
    ``κ = κ0 + m / (1000 EI)``, positions ``p = p_L − Q (cos θ, sin θ)``.
    3D: ``x = [T, D1]`` ((N, 3) tangents and, for a pre-shaped rod, the Bishop director
    d1); ``G = X − X_L + Q (ω × X)`` with ``ω = m_⊥ / (1000 EI) + k1 d1 + k2 d2``.
    Both with ``m_j = Σ_{k: s̃_k < s_j} (p_j − p̃_k) × F_k``.
    """

    def __init__(
        self,
        grid: Grid,
        dim: int,
        ei: np.ndarray,
        kappa0: np.ndarray | None,
        p_base: np.ndarray,
        t_base: np.ndarray,
        d1_base: np.ndarray | None,
        loads: Sequence[LoadSpec],
    ) -> None:
        self.grid, self.dim, self.loads = grid, dim, list(loads)
        self.inv_ei = 1.0 / (MN_PER_N * ei)
        self.kappa0 = kappa0
        self.p_base, self.t_base, self.d1_base = p_base, t_base, d1_base
        self.rest = kappa0 is not None and bool(np.any(kappa0 != 0.0))
        q = grid.Q
        self.bidx = [grid.boundary_index(ld.s) for ld in self.loads]
        self.node = [grid.first_node(b) for b in self.bidx]
        # nodes proximal to load k: their whole domain lies in [s̃_k, L]
        self.mask = [grid.dom >= b for b in self.bidx]
        self.dq = [
            m[:, None] * (q - q[l][None, :]) for m, l in zip(self.mask, self.node, strict=True)
        ]

    # -- shared pieces
    def initial_guess(self) -> np.ndarray:
        n = self.grid.n
        if self.dim == 2:
            return np.full(n, np.arctan2(self.t_base[1], self.t_base[0]))
        x = [np.tile(self.t_base, (n, 1))]
        if self.rest:
            x.append(np.tile(self.d1_base, (n, 1)))
        return np.concatenate([v.ravel() for v in x])

    def tangents(self, x: np.ndarray) -> np.ndarray:
        if self.dim == 2:
            return np.stack([np.cos(x), np.sin(x)], axis=1)
        return x[: 3 * self.grid.n].reshape(-1, 3)

    def positions(self, x: np.ndarray) -> np.ndarray:
        return self.p_base[None, :] - self.grid.Q @ self.tangents(x)

    def forces(self, x: np.ndarray, lam: float) -> np.ndarray:
        """Realized global load vectors (K, dim) in mN at load factor ``lam``."""
        t = self.tangents(x)
        out = np.zeros((len(self.loads), self.dim))
        for k, ld in enumerate(self.loads):
            tl = t[self.node[k]]
            if ld.dead:
                out[k] = lam * ld.vec
            elif self.dim == 2:
                out[k] = lam * (ld.fn * np.array([-tl[1], tl[0]]) + ld.ft * tl)
            else:
                out[k] = contact_force_3d(ld, tl, lam)
        return out

    # -- 2D
    def _planar(self, th: np.ndarray, lam: float, jac: bool):
        q, n = self.grid.Q, self.grid.n
        c, s = np.cos(th), np.sin(th)
        px = self.p_base[0] - q @ c
        py = self.p_base[1] - q @ s
        m = np.zeros(n)
        dm = np.zeros((n, n)) if jac else None
        for k, ld in enumerate(self.loads):
            l, mk = self.node[k], self.mask[k]
            if ld.dead:
                fx, fy = lam * ld.vec
            else:
                fx = lam * (-ld.fn * s[l] + ld.ft * c[l])
                fy = lam * (ld.fn * c[l] + ld.ft * s[l])
            ax, ay = (px - px[l]) * mk, (py - py[l]) * mk
            m += ax * fy - ay * fx
            if jac:
                # ∂p_j/∂θ_i = Q_ji (sin θ_i, −cos θ_i)  ⇒  ∂m_j/∂θ_i = dq_ji (F·t_i)
                dm += self.dq[k] * (fx * c + fy * s)[None, :]
                if not ld.dead:
                    dfx = lam * (-ld.fn * c[l] - ld.ft * s[l])
                    dfy = lam * (-ld.fn * s[l] + ld.ft * c[l])
                    dm[:, l] += ax * dfy - ay * dfx
        kappa = m * self.inv_ei
        if self.kappa0 is not None:
            kappa = kappa + self.kappa0[:, 0]
        th_base = np.arctan2(self.t_base[1], self.t_base[0])
        g = th - th_base + q @ kappa
        if not jac:
            return g, None
        return g, np.eye(n) + q @ (self.inv_ei[:, None] * dm)

    # -- 3D
    def _local(self, t, d1, m):
        """Pointwise integrands (fT, fD) from tangent, director and moment, all (N, 3)."""
        b = m * self.inv_ei[:, None]
        ft = _cross(b, t)
        if not self.rest:
            return ft, None
        k1, k2 = self.kappa0[:, 0:1], self.kappa0[:, 1:2]
        d2 = _cross(t, d1)
        ft = ft + k1 * _cross(d1, t) + k2 * _cross(d2, t)
        w = b - np.sum(b * t, axis=1, keepdims=True) * t + k1 * d1 + k2 * d2
        return ft, _cross(w, d1)

    def _spatial(self, x: np.ndarray, lam: float, jac: bool):
        q, n = self.grid.Q, self.grid.n
        t = x[: 3 * n].reshape(n, 3)
        d1 = x[3 * n :].reshape(n, 3) if self.rest else None
        p = self.p_base[None, :] - q @ t
        m = np.zeros((n, 3))
        forces, arms = [], []
        for k, ld in enumerate(self.loads):
            l = self.node[k]
            f = lam * ld.vec if ld.dead else contact_force_3d(ld, t[l], lam)
            a = (p - p[l]) * self.mask[k][:, None]
            m += _cross(a, np.broadcast_to(f, a.shape))
            forces.append(f)
            arms.append(a)
        ft, fd = self._local(t, d1, m)
        targets = [self.t_base] + ([self.d1_base] if self.rest else [])
        blocks = [ft] + ([fd] if self.rest else [])
        g = np.concatenate(
            [(v - tb[None, :] + q @ f).ravel() for v, tb, f in zip(
                [t] + ([d1] if self.rest else []), targets, blocks, strict=True)]
        )
        if not jac:
            return g, None
        nb = len(blocks)
        # local Jacobians by complex step: exact to rounding, and the integrands are analytic
        h = 1e-30
        eye = np.eye(3)
        ins = [t, m] + ([d1] if self.rest else [])
        loc = [[np.zeros((n, 3, 3)) for _ in ins] for _ in range(nb)]
        for v in range(len(ins)):
            for a in range(3):
                pert = [u.astype(complex) for u in ins]
                pert[v] = pert[v] + 1j * h * eye[a]
                tt, mm = pert[0], pert[1]
                dd = pert[2] if self.rest else None
                outs = self._local(tt, dd, mm)
                for o in range(nb):
                    loc[o][v][:, :, a] = outs[o].imag / h
        # ∂m_j/∂t_i = Σ_k dq_k[j, i] [F_k]×  (+ follower term at the load node)
        nv = nb * 3 * n
        jf = np.zeros((nb, n, 3, nv))
        for o in range(nb):
            lt, lm = loc[o][0], loc[o][1]
            blk = np.zeros((n, 3, n, 3))
            idx = np.arange(n)
            blk[idx, :, idx, :] = lt
            for k, ld in enumerate(self.loads):
                bk = lm @ _skew(forces[k])  # (n, 3, 3)
                blk += self.dq[k][:, None, :, None] * bk[:, :, None, :]
                if not ld.dead:
                    l = self.node[k]
                    dfdt = np.zeros((3, 3))
                    for a in range(3):
                        tc = t[l].astype(complex) + 1j * h * eye[a]
                        dfdt[:, a] = contact_force_3d(ld, tc, lam).imag / h
                    blk[:, :, l, :] += lm @ (_skew(arms[k]) @ dfdt)
            jf[o, :, :, : 3 * n] = blk.reshape(n, 3, 3 * n)
            if self.rest:
                ld_ = loc[o][2]
                dblk = np.zeros((n, 3, n, 3))
                dblk[idx, :, idx, :] = ld_
                jf[o, :, :, 3 * n :] = dblk.reshape(n, 3, 3 * n)
        jg = np.concatenate(
            [(q @ jf[o].reshape(n, -1)).reshape(3 * n, nv) for o in range(nb)], axis=0
        )
        jg[np.arange(nv), np.arange(nv)] += 1.0
        return g, jg

    def __call__(self, x: np.ndarray, lam: float, jac: bool = True):
        if self.dim == 2:
            return self._planar(x, lam, jac)
        return self._spatial(x, lam, jac)

