"""Constrained Gauss–Newton on ``x = [F, s]`` (the seed paper's eq. 3).

Each step linearizes the model shape ``p(F, s) = A(s) F`` (plus the anchor) around the
iterate, ``p(x + Δx) ≈ p(x) + [A, ∂p/∂s] Δx`` (``∂p/∂s`` from
:meth:`rodforce.solver.model.rod.RodModel.position_jacobian_s`), and takes a Levenberg–Marquardt
step (unit-scaled columns, damping adapted; a step is accepted only if the residual
drops).

The paper's *adaptive constraint matrix* C: constraints (ii)–(iv), the search range
and a force bound are linearized at the iterate, ``c + G Δx ≤ 0``, and each step is the
exact solution of that small QP (DAQP, an active-set method). Its binding rows
``G_W`` are the constraints that bind, and the step lies in ``null(G_W)`` = range(C):
``Δx = C Δx^c`` with ``Δx^c`` the least-squares step of ``A^c = J C`` — spacing that
binds ties ``Δs_k = Δs_{k+1}``, friction that binds keeps the force on the cone's
edge, a binding sign rule freezes ``F_t = 0``, a range end freezes ``s_k``; a
constraint is released exactly when its multiplier says the residual drops by leaving
it. After each step the iterate is projected back onto the exact constraints
(tangents move with s).

Friction ``|F_t| ≤ μ |F_n|`` is stated for a chosen unit normal ``u ⊥ t`` as
``|t·F| ≤ μ u·F``, which implies it: in 2D ``u = ±n`` with the side of the start kept
(a force can only change side through zero), in 3D u is the force's current normal
direction, re-taken every step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from rodforce.constraints import ConstraintSet
from rodforce.constraints.friction import tangential_normal
from rodforce.solver.fit.small_qp import solve_small_qp
from rodforce.solver.fit.support_fit import constrained_forces
from rodforce.solver.model.rod import Linearization, RodModel

MAX_STEPS = 100
REL_TOL = 1e-7  # relative decrease of the residual per step that counts as converged


@dataclass
class GNResult:
    """A converged (or stopped) Gauss–Newton run: positions (K,) mm, forces (K, d) mN."""

    s_mm: np.ndarray
    forces_mN: np.ndarray
    rss: float
    steps: int
    converged: bool
    sign: int


class _Objective:
    """Residual and Jacobian of the linearized model on one linearization."""

    def __init__(self, model: RodModel, lin: Linearization):
        self.model, self.lin = model, lin
        self.yr = model.project(model.y - model.offset(lin))
        self.dt_nodes = np.diff(lin.tangents, axis=0) / np.diff(model.s)[:, None]

    def residual(self, s: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residual (n*d,) mm and the projected design (n*d, K*d) at ``s``."""
        A = self.model.project(self.model.design(self.lin, s))
        return self.yr - A @ F.ravel(), A

    def jacobian(self, A: np.ndarray, s: np.ndarray, F: np.ndarray) -> np.ndarray:
        """``∂p/∂x`` (n*d, K*d + K) for x = [F, s], given the projected design ``A``."""
        Js = self.model.project(self.model.position_jacobian_s(self.lin, s, F))
        return np.hstack([A, Js])

    def tangent_frames(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit tangents (K, d) at ``s`` and their derivatives d t / d s (K, d) 1/mm."""
        t = self.model.tangents_at(self.lin, s)
        seg = np.clip(np.searchsorted(self.model.s, s) - 1, 0, len(self.dt_nodes) - 1)
        raw = self.dt_nodes[seg]
        return t, raw - np.einsum("kd,kd->k", raw, t)[:, None] * t


class _Rules:
    """The constraints of one run, linearized at the iterate as ``c + G Δx ≤ 0``.

    ``sign`` is +1 / −1 (common sign of F_t), 0 (F_t = 0) or None (no sign rule: one
    force with an unknown sliding direction). Friction is stated for a chosen unit
    normal direction ``u_k ⊥ t_k`` as ``|t_k·F_k| ≤ μ u_k·F_k`` (which implies the
    true cone since ``u·F ≤ |F_n|``): in 2D ``u = σ_k n`` with the side σ_k of the
    start kept for the run (a force changes side only through zero), in 3D ``u`` is
    the current normal direction of the force, re-taken every step.
    """

    def __init__(self, cs: ConstraintSet, sign: int | None, sides: np.ndarray, d: int):
        self.cs, self.sign, self.sides, self.d = cs, sign, sides, d
        self.K = len(sides)
        self.n = self.K * d + self.K

    def normals(self, tangents: np.ndarray, dtangents: np.ndarray, F: np.ndarray):
        """Chosen normal directions u (K, d) and d u / d s (K, d)."""
        if self.d == 2:
            n = np.stack([-tangents[:, 1], tangents[:, 0]], 1)
            dn = np.stack([-dtangents[:, 1], dtangents[:, 0]], 1)
            return n * self.sides[:, None], dn * self.sides[:, None]
        _, fn = tangential_normal(F, tangents)
        nrm = np.linalg.norm(fn, axis=1, keepdims=True)
        seed = np.eye(3)[np.argmin(np.abs(tangents), axis=1)]
        alt = seed - np.einsum("kd,kd->k", seed, tangents)[:, None] * tangents
        u = np.where(nrm > 1e-9, fn / np.maximum(nrm, 1e-300), alt)
        u -= np.einsum("kd,kd->k", u, tangents)[:, None] * tangents
        return u / np.linalg.norm(u, axis=1, keepdims=True), np.zeros_like(u)

    def linearize(self, tangents, dtangents, s, F):
        """``(c, G, c_eq, G_eq)``: inequality and equality rows on Δx = [ΔF, Δs]."""
        K, d, n = self.K, self.d, self.n
        off = K * d
        rows, vals, eq_rows, eq_vals = [], [], [], []

        def row(k, dF, ds):
            g = np.zeros(n)
            g[k * d : (k + 1) * d] = dF
            g[off + k] = ds
            return g

        u, du = self.normals(tangents, dtangents, F)
        ft = np.einsum("kd,kd->k", F, tangents)
        dft = np.einsum("kd,kd->k", F, dtangents)
        fu = np.einsum("kd,kd->k", F, u)
        dfu = np.einsum("kd,kd->k", F, du)
        mu = self.cs.friction.mu
        for k in range(K):
            if self.d == 2:  # stay on the start's side of the wire
                rows.append(row(k, -u[k], -dfu[k]))
                vals.append(-fu[k])
            if self.sign == 0:
                eq_rows.append(row(k, tangents[k], dft[k]))
                eq_vals.append(ft[k])
                continue
            if mu is not None:
                for sg in (1.0, -1.0):
                    rows.append(row(k, sg * tangents[k] - mu * u[k], sg * dft[k] - mu * dfu[k]))
                    vals.append(sg * ft[k] - mu * fu[k])
            if self.sign is not None:
                rows.append(row(k, -self.sign * tangents[k], -self.sign * dft[k]))
                vals.append(-self.sign * ft[k])
        rng = self.cs.search_range
        for k in range(K):
            g = np.zeros(n)
            g[off + k] = 1.0
            rows += [g, -g]
            vals += [s[k] - rng.hi_mm, rng.lo_mm - s[k]]
        for k in range(K - 1):
            g = np.zeros(n)
            g[off + k], g[off + k + 1] = 1.0, -1.0
            rows.append(g)
            vals.append(s[k] - s[k + 1] + self.cs.spacing.min_spacing_mm)
        shape = (-1, n)
        return (np.array(vals), np.array(rows).reshape(shape), np.array(eq_vals),
                np.array(eq_rows).reshape(shape))

    def restore(self, tangents: np.ndarray, s: np.ndarray, F: np.ndarray):
        """Project an iterate back onto the exact (non-linearized) constraints."""
        order = np.argsort(s, kind="stable")
        s, F, tangents = self.cs.search_range.clip(s[order]), F[order], tangents[order]
        gap, hi = self.cs.spacing.min_spacing_mm, self.cs.search_range.hi_mm
        for k in range(1, len(s)):
            s[k] = max(s[k], s[k - 1] + gap)
        for k in range(len(s) - 1, -1, -1):
            top = hi if k == len(s) - 1 else s[k + 1] - gap
            s[k] = min(s[k], top)
        ft, fn = tangential_normal(F, tangents)
        if self.d == 2:  # a force on the wrong side has no normal part left
            n = np.stack([-tangents[:, 1], tangents[:, 0]], 1) * self.sides[:, None]
            fn = np.where(np.einsum("kd,kd->k", fn, n)[:, None] < 0, 0.0, fn)
        mu = self.cs.friction.mu
        if self.sign == 0:
            ft = np.zeros_like(ft)
        else:
            if self.sign is not None:
                ft = np.where(self.sign * ft < 0, 0.0, ft)
            if mu is not None:
                lim = mu * np.linalg.norm(fn, axis=1)
                ft = np.clip(ft, -lim, lim)
        F = fn + ft[:, None] * tangents
        return s, F


def _step(J, r, lam, c, G, c_eq, G_eq):
    """Damped GN step under the linearized rules: the QP
    ``min ‖J Δ − r‖² + λ ‖D Δ‖²  s.t.  c + G Δ ≤ 0, c_eq + G_eq Δ = 0`` in scaled
    variables (unit columns of J). Its active set is the adaptive constraint matrix:
    the step lives in the null space of the binding rows."""
    d = np.sqrt(np.maximum(np.einsum("ij,ij->j", J, J), 1e-18))
    Js = J / d
    H = Js.T @ Js + lam * np.eye(len(d))
    g = Js.T @ r
    sol = solve_small_qp(H, g, G / d if len(G) else None, -c if len(G) else None,
                         G_eq / d if len(G_eq) else None, -c_eq if len(G_eq) else None)
    return None if sol.x is None else sol.x / d


def _sign_rule(cs: ConstraintSet, K: int, sign: int) -> int | None:
    """The sign rule GN enforces: none for one force with an unknown direction."""
    if cs.sliding.sliding == "unknown" and K == 1:
        return None
    return sign


def gauss_newton(
    model: RodModel,
    lin: Linearization,
    s0: np.ndarray,
    F0: np.ndarray,
    cs: ConstraintSet,
    sign: int | None,
    max_steps: int = MAX_STEPS,
    deadline: float | None = None,
) -> GNResult:
    """Constrained Levenberg–Marquardt on ``x = [F, s]`` from ``(s0, F0)`` (see module doc).

    Parameters
    ----------
    s0 : (K,) mm; F0 : (K, d) mN.
    sign : +1, −1 (common sign of the tangential parts), 0 (no tangential part) or
        None (no sign rule).
    deadline : float, optional
        ``time.perf_counter()`` value after which the run stops where it is.
    """
    obj = _Objective(model, lin)
    K, d = F0.shape
    order = np.argsort(np.asarray(s0, float), kind="stable")
    s0, F0 = np.asarray(s0, float)[order], np.asarray(F0, float)[order]
    t0 = model.tangents_at(lin, s0)
    sides = np.sign(F0[:, 1] * t0[:, 0] - F0[:, 0] * t0[:, 1]) if d == 2 else np.ones(K)
    sides[sides == 0] = 1.0
    rules = _Rules(cs, _sign_rule(cs, K, sign), sides, d)
    s, F = rules.restore(t0, s0, F0.copy())
    r, A = obj.residual(s, F)
    cost = float(r @ r)
    lam, steps, converged = 1e-3, 0, False
    while steps < max_steps:
        if deadline is not None and time.perf_counter() > deadline:
            break
        steps += 1
        J = obj.jacobian(A, s, F)
        c, G, c_eq, G_eq = rules.linearize(*obj.tangent_frames(s), s, F)
        improved = False
        while lam < 1e8:
            delta = _step(J, r, lam, np.minimum(c, 0.0), G, c_eq, G_eq)
            if delta is None:
                lam *= 10.0
                continue
            dF, ds = delta[: K * d].reshape(K, d), delta[K * d :]
            s_try, F_try = rules.restore(model.tangents_at(lin, s + ds), s + ds, F + dF)
            r_try, A_try = obj.residual(s_try, F_try)
            cost_try = float(r_try @ r_try)
            if cost_try < cost:
                # A small step only means convergence when it is not damping's doing.
                small = lam <= 1e-2 and np.max(np.abs(s_try - s)) < 1e-3 and np.max(
                    np.abs(F_try - F)) < 1e-3 * max(1.0, np.abs(F).max())
                converged = cost - cost_try <= REL_TOL * cost + 1e-14 or small
                s, F, r, A, cost = s_try, F_try, r_try, A_try, cost_try
                lam = max(lam / 3.0, 1e-9)
                improved = True
                break
            lam *= 4.0
        if not improved or converged:
            converged = converged or not improved
            break
    return GNResult(s, F, cost, steps, converged, sign)


def initial_forces(
    model: RodModel, lin: Linearization, s_mm: np.ndarray, cs: ConstraintSet
) -> tuple[np.ndarray, int] | None:
    """Constrained least-squares forces (K, d) at fixed positions, and their sliding sign."""
    A = model.project(model.design(lin, s_mm))
    yr = model.project(model.y - model.offset(lin))
    qp = constrained_forces(A.T @ A, A.T @ yr, model.tangents_at(lin, s_mm), cs.friction,
                            cs.sliding)
    if qp is None:
        return None
    return qp.x.reshape(len(s_mm), model.dim), int(qp.pattern[0])


def normal_forces(model: RodModel, lin: Linearization, s_mm: np.ndarray) -> np.ndarray:
    """Least-squares forces (K, d) restricted to the normal planes at ``s_mm``."""
    t = model.tangents_at(lin, s_mm)
    K, d = t.shape
    if d == 2:
        N = np.stack([-t[:, 1], t[:, 0]], 1)[:, :, None]
    else:
        seed = np.eye(3)[np.argmin(np.abs(t), axis=1)]
        n1 = seed - np.einsum("kd,kd->k", seed, t)[:, None] * t
        n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
        N = np.stack([n1, np.cross(t, n1)], 2)
    B = np.zeros((K * d, K * (d - 1)))
    for k in range(K):
        B[k * d : (k + 1) * d, k * (d - 1) : (k + 1) * (d - 1)] = N[k]
    A = model.project(model.design(lin, s_mm)) @ B
    yr = model.project(model.y - model.offset(lin))
    x = np.linalg.lstsq(A, yr, rcond=None)[0]
    return (B @ x).reshape(K, d)
