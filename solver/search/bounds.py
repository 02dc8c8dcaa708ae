"""Lower bounds for the exact support search (method ``global``).

On the reduced Gram system of a candidate grid (``rss(F) = Fᵀ H F − 2 gᵀ F + yy``,
:mod:`rodforce.solver.model.grid`), in each candidate's local frame (:class:`LocalGram`):

- :func:`enumerate_unconstrained`: the unconstrained least-squares residual of *every*
  spacing-feasible support of 1, 2 or 3 candidates, by block Schur complements
  (deflate by the first force, then by the second) with closed-form d×d algebra,
  compiled (:mod:`rodforce.solver.search.schur_jit`). Run on the Lagrangian Gram of
  :func:`bound_system`, each value is a valid lower bound of that support's
  constrained residual; run on the normal components alone it is the exact residual
  of purely normal forces, a feasible point and hence an upper bound.
- :func:`dual_bounds`: a tighter bound per support (best multiplier on a grid, then
  the sliding half-spaces), for the few supports the bulk bound cannot prune.

Numerics: a Schur complement whose pivot falls below :data:`PIVOT_TOL` of the
undeflated diagonal is not trusted and its support gets the bound −inf (it will be
solved exactly rather than pruned on a rounding error).

Arrays: candidates ``M``, dimension ``d`` ∈ {2, 3}, stacked forces ``x`` (K*d,) mN.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rodforce.constraints.friction import SlidingDirection
from rodforce.errors import InputError
from rodforce.solver import jit
from rodforce.solver.fit.batch_qp import block_frames, local_frames, solve_faces
from rodforce.solver.search import dual_jit, schur_jit, schur_numpy
from rodforce.solver.search.multipliers import best_multipliers, cholesky_batch, forward_batch

PIVOT_TOL = 1e-8
"""Relative pivot below which a Schur complement is treated as singular (its bound is
-inf): rounding then stays below 1e-8 of the residual scale, the pruning margin."""
LAMBDA_GRID = (1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 1e-2)
"""Multipliers λ (relative to the median normal diagonal) tried per support by
:func:`dual_bounds`; every λ ≥ 0 gives a valid bound, the best one is kept. The small
ones matter with a known anchor, where the tangential parts are observable: there the
best multipliers were 1e-11–1e-6, and from 1e-6 up 15 % of a frame's open three-force
supports had no positive definite Lagrangian at all (bound −inf)."""
MULTIPLIER_STEPS = 12
"""Projected Newton steps of the per-force multipliers (:func:`dual_bounds`)."""
TRIPLE_CHUNK = 16
"""First indices per compiled triple pass: the deadline is polled between passes (a
pass over 16 first indices of a 141-candidate 3D grid is a few milliseconds)."""


@dataclass
class Enumeration:
    """Unconstrained residuals (mm²) of every feasible support of one size.

    ``supports`` (N, K) candidate indices, increasing; ``rss`` (N,); ``complete`` is
    False when the deadline stopped the enumeration, and then ``rest_bound`` is a
    valid lower bound for every support not listed.
    """

    supports: np.ndarray
    rss: np.ndarray
    complete: bool = True
    rest_bound: float = np.inf


def enumerate_unconstrained(
    H: np.ndarray,
    g: np.ndarray,
    yy: float,
    s_mm: np.ndarray,
    d: int,
    sizes: tuple[int, ...],
    min_spacing_mm: float,
    expired: Callable[[], bool] | None = None,
) -> dict[int, Enumeration]:
    """Residual of the unconstrained least-squares fit of every support of each size in
    ``sizes`` (each ≤ 3), sharing the Schur complements between sizes.

    Supports are increasing index tuples whose candidates are at least
    ``min_spacing_mm`` apart. ``expired()`` is polled between first indices (K = 3);
    a triple enumeration cut short is marked incomplete with ``rest_bound = -inf``.
    """
    M = len(s_mm)
    out: dict[int, Enumeration] = {}
    if 0 in sizes:
        out[0] = Enumeration(np.zeros((1, 0), dtype=np.int64), np.array([yy]))
    if max(sizes) == 0:
        return out
    if max(sizes) > 3:
        raise InputError("contacts.max_forces", "the exact search handles at most 3 forces")
    if sizes == (3,) and expired is not None and expired():
        # Nothing of the triples was seen: skip the pair pass they would start with
        # (on fine grids it alone overran the deadline, once per bound pass).
        out[3] = Enumeration(np.zeros((0, 3), dtype=np.int64), np.zeros(0), False, -np.inf)
        return out
    Hc = np.ascontiguousarray(H.reshape(M, d, M, d).transpose(1, 3, 0, 2))
    gc = np.ascontiguousarray(g.reshape(M, d).T)
    ref = np.ascontiguousarray(np.max(np.diagonal(H).reshape(M, d), axis=1))
    s_mm = np.ascontiguousarray(s_mm, dtype=float)
    tol = 1e-9
    spacing = float(min_spacing_mm - tol)  # j, k both in a support: s_k − s_j ≥ spacing
    # First second index of each first one (never the candidate itself at spacing 0).
    first = np.maximum(np.searchsorted(s_mm, s_mm + min_spacing_mm - tol, side="left"),
                       np.arange(M) + 1).astype(np.int64)
    if jit.CACHED:
        dim = schur_jit.dim_tag(d)
        red1, red2 = schur_jit.pair_drops(Hc, gc, ref, s_mm, spacing, PIVOT_TOL, dim)
    else:  # no compile cache here: the numpy passes, the same values
        red1, red2, sup3, val3, done = schur_numpy.pairs_and_triples(
            Hc, gc, ref, float(yy), s_mm, spacing, first, 3 in sizes, expired)
    if 1 in sizes:
        out[1] = Enumeration(np.arange(M)[:, None], _nan_low(yy - red1))
    if 2 in sizes:
        ok = (s_mm[None, :] - s_mm[:, None]) >= spacing  # [i, j]: j after i
        i, j = np.nonzero(np.triu(ok, 1))
        out[2] = Enumeration(np.stack([i, j], 1), _nan_low(yy - red1[i] - red2[j, i]))
    if 3 not in sizes:
        return out
    if not jit.CACHED:
        out[3] = Enumeration(sup3, val3, done, np.inf if done else -np.inf)
        return out
    Hb = np.ascontiguousarray(H.reshape(M, d, M, d).transpose(0, 2, 1, 3))
    N = schur_jit.count_triples(first, s_mm, spacing, 0, M)
    # int32 indices: a 192-candidate grid has 862 752 triples, and the search only ever
    # gathers a few hundred of them.
    sup = np.empty((N, 3), dtype=np.int32)
    val = np.empty(N)
    n, complete = 0, True
    for i0 in range(0, M, TRIPLE_CHUNK):
        if expired is not None and expired():
            complete = False
            break
        n = schur_jit.triple_values(Hb, gc, ref, red1, float(yy), first, s_mm, spacing,
                                    PIVOT_TOL, i0, min(i0 + TRIPLE_CHUNK, M), dim, sup, val, n)
    out[3] = Enumeration(sup[:n], val[:n], complete, np.inf if complete else -np.inf)
    return out


def _nan_low(v: np.ndarray) -> np.ndarray:
    """NaN (inf − inf from an unbounded relaxation) becomes -inf: no bound."""
    return np.where(np.isnan(v), -np.inf, v)


@dataclass
class BoundSystem:
    """The Gram system whose unconstrained minima bound the constrained ones from below.

    Coordinates are local per candidate (tangential part first). With friction
    ``μ > 0`` the Gram is the Lagrangian ``H + λ Σ_j (t_j t_jᵀ − μ² P⊥_j)``: for any
    ``λ ≥ 0`` and any friction-feasible F the added term is ≤ 0, so its minimum is a
    valid lower bound (weak duality), and the small ridge λ on the nearly unobservable
    tangential parts is what keeps the Schur complements accurate. λ_j = ρ ν_j with ν_j
    the candidate's mean normal diagonal (one multiplier per force is still a valid
    Lagrangian); ``lam`` records ρ. With ``μ = 0`` or
    no sliding (``F_t = 0``) the tangential parts are dropped (exact, ``d_eff = d − 1``).
    """

    H: np.ndarray
    g: np.ndarray
    d_eff: int
    lam: float
    scale: float  # median normal diagonal of the local Gram (mm²/mN²)


def support_values(bs: BoundSystem, yy: float, supports: np.ndarray) -> np.ndarray:
    """Unconstrained residual (N,) on ``bs`` of each support (N, K), one small solve per
    support: what :func:`enumerate_unconstrained` gives for them, for a few supports
    rather than all. −inf (no information) where a Cholesky pivot of the sub-Gram falls
    below ``PIVOT_TOL`` of its diagonal entry, the test of the bulk pass."""
    N = len(supports)
    if N == 0:
        return np.zeros(0)
    de = bs.d_eff
    cols = (supports[:, :, None] * de + np.arange(de)).reshape(N, -1)
    val, _ = _cholesky_value(bs.H[cols[:, :, None], cols[:, None, :]], bs.g[cols])
    return yy + 2.0 * val


@dataclass
class LocalGram:
    """The grid Gram in each candidate's local frame (tangential part first).

    ``H4[i, p, j, q]`` (M, d, M, d), ``g`` (M, d), ``normal_diag`` (M,): the mean normal
    diagonal of each candidate (mm²/mN²).
    """

    H4: np.ndarray
    g: np.ndarray
    normal_diag: np.ndarray

    @classmethod
    def build(cls, H: np.ndarray, g: np.ndarray, tangents: np.ndarray) -> LocalGram:
        M, d = tangents.shape
        fr = local_frames(tangents)  # (M, d, d), columns [t, n...]
        # Rotate the rows of each block by its candidate's frame (batched matmul), then
        # the columns (written out: d² products of (M·d, M) arrays).
        T = np.matmul(fr.transpose(0, 2, 1), H.reshape(M, d, M * d)).reshape(M, d, M, d)
        out = np.zeros((M, d, M, d))
        for q in range(d):
            for b in range(d):
                out[:, :, :, q] += T[:, :, :, b] * fr[:, b, q][None, None, :]
        gl = np.einsum("iap,ia->ip", fr, g.reshape(M, d))
        diag = np.einsum("ipip->ip", out)
        return cls(out, gl, np.mean(diag[:, 1:], axis=1))


def bound_system(
    local: LocalGram, mu: float | None, no_tangential: bool, rho: float = 1e-5
) -> BoundSystem:
    """:class:`BoundSystem` with relative multiplier ``rho`` (λ_j = ρ ν_j)."""
    M, d = local.g.shape
    scale = float(np.median(local.normal_diag))
    if no_tangential or mu == 0:
        return BoundSystem(local.H4[:, 1:, :, 1:].reshape(M * (d - 1), -1),
                           local.g[:, 1:].reshape(-1), d - 1, 0.0, scale)
    Hl = local.H4
    lam = 0.0
    if mu is not None:
        # One multiplier per candidate, proportional to its own normal stiffness: a
        # common λ would swamp the weak candidates near the base.
        lam_j = rho * local.normal_diag
        lam = rho
        Hl = Hl.copy()
        idx = np.arange(M)
        Hl[idx, 0, idx, 0] += lam_j
        for p in range(1, d):
            Hl[idx, p, idx, p] -= lam_j * mu * mu
    return BoundSystem(Hl.reshape(M * d, M * d), local.g.reshape(-1), d, lam, scale)


def dual_bounds(
    Hs: np.ndarray, gs: np.ndarray, tangents: np.ndarray, mu: float,
    sliding: SlidingDirection, rhos: tuple[float, ...] = LAMBDA_GRID,
    per_force: bool = False, compiled: bool = True,
) -> np.ndarray:
    """Per-support lower bound (B,) of ``min ½xᵀHx − gᵀx`` under friction and sliding.

    The Lagrangian ``½xᵀ(H + Σ λ_k D_k)x − gᵀx`` with ``D_k = ν_k (t tᵀ − μ² P⊥)`` on
    force k's block (ν_k its mean normal diagonal) is ≤ the objective on the friction
    set for every λ ≥ 0 (weak duality). The best common λ of a grid is found first (a λ
    at which the Gram is not positive definite is skipped), then with ``per_force`` one
    λ per force from there (:func:`rodforce.solver.search.multipliers.best_multipliers`, ~3× the
    cost:
    for the supports the common one leaves open), and the Lagrangian is then
    minimized exactly over the sliding rule's half-spaces
    (``sign · F_t ≥ 0``, the convex hull of the friction set for each sign), by the
    face enumeration of :func:`constrained_batch` without the friction rows.
    Parameters as :func:`constrained_batch`.

    ``compiled`` (the default) computes it support by support in
    :func:`rodforce.solver.search.dual_jit.dual_values`, 5× faster; the numpy batches
    below are the reference it is tested against (equal to ~1e-14 with a common
    multiplier, ~1e-8 relative per force, where the Newton paths round differently).
    """
    B, K, d = tangents.shape
    Q = block_frames(tangents)
    Qt = Q.transpose(0, 2, 1)
    Hl = Qt @ Hs @ Q
    gl = (Qt @ gs[..., None])[..., 0]
    diag = np.diagonal(Hl, axis1=1, axis2=2).reshape(B, K, d)
    w = np.concatenate([np.ones((B, K, 1)), np.full((B, K, d - 1), -mu * mu)], 2)
    w = (w * np.mean(diag[..., 1:], axis=2, keepdims=True)).reshape(B, K * d)
    if compiled and jit.CACHED:
        sel, codes, signs = dual_jit.sliding_faces(K, d, tuple(sliding.signs()))
        return dual_jit.dual_values(np.ascontiguousarray(Hl), np.ascontiguousarray(gl), w,
                                    np.asarray(rhos, dtype=float), K, d, bool(per_force),
                                    sel, codes, signs, PIVOT_TOL, MULTIPLIER_STEPS)
    eye = np.eye(K * d)
    best = np.full(B, -np.inf)
    best_rho = np.full(B, np.nan)
    for rho in rhos:
        val, ok = _cholesky_value(Hl + eye * (rho * w)[:, None, :], gl)
        better = ok & (val > best)
        best = np.where(better, val, best)
        best_rho = np.where(better, rho, best_rho)
    shift = np.nan_to_num(best_rho)[:, None] * w  # the Lagrangian's diagonal term
    if per_force and K > 1:  # then one multiplier per force, from the best common one
        W = np.zeros((B, K, K * d))
        for k in range(K):
            W[:, k, k * d:(k + 1) * d] = w[:, k * d:(k + 1) * d]
        rho0 = np.repeat(np.nan_to_num(best_rho)[:, None], K, axis=1)
        q, rho_k = best_multipliers(Hl, gl, W, rho0, PIVOT_TOL, MULTIPLIER_STEPS)
        better = q > best
        best = np.where(better, q, best)
        shift = np.where(better[:, None], np.einsum("bkn,bk->bn", W, rho_k), shift)
    has = np.isfinite(best)
    if np.any(has):
        Hb = Hl[has] + eye * shift[has][:, None, :]
        hull, _, _ = solve_faces(Hb, gl[has], K, d, None, sliding.signs(), False)
        best[has] = np.maximum(best[has], hull)
    return best


def _cholesky_value(H: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``min ½xᵀHx − gᵀx = −½ gᵀH⁻¹g`` (B,) by a batched Cholesky, and the mask of
    numerically positive definite H (B, n, n); the others get −inf."""
    L, ok = cholesky_batch(H, PIVOT_TOL)
    z = forward_batch(L, g)
    return np.where(ok, -0.5 * np.sum(z * z, axis=1), -np.inf), ok
