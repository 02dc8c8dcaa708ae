"""95 % intervals for force magnitudes that respect the friction constraint.

The plain least-squares covariance is wrong in both directions here: left free, the
tangential part of a force is nearly unobservable (its variance is enormous), and once
the friction bound is active, the covariance of the active set ignores that the bound
switches sides from frame to frame. So the interval is a profile-likelihood one:

    the set of forces F_k with  (F_k − F̃_k)ᵀ S_k (F_k − F̃_k) ≤ q_k + χ²₁(0.95) σ²,
    intersected with the friction cone and the sliding rule,

where F̃_k is the unconstrained least-squares estimate, ``S_k = ((H⁻¹)_kk)⁻¹`` the
information about F_k with every other force and the anchor profiled out, σ² the
residual noise variance, and ``q_k`` the excess of the constrained estimate (so the
set is never empty). The interval of the magnitude is the range of ``|F_k|`` over that
set, bounded from outside through the extremes of ``c·F_k`` over a set of directions c
(:func:`magnitude_range`); the extremes of a linear function over an ellipsoid cut by at
most three half-spaces are found exactly by enumerating which half-spaces are active
(closed form for each; :mod:`rodforce.solver.uncertainty.extremes`).

Two things widen it after that (:mod:`rodforce.solver.fit.support_fit`):

- the model's own error, a fraction of the frame's largest force
  (:func:`model_error_mN`), combined in quadrature (:func:`with_model_error`);
- where the data contradict the friction or sliding rule (the residual falls by more
  than 30 σ² without it), the interval is the hull of the one under the rule and the one
  without it (:func:`hull`): either the rule holds or the data are right, and the reply
  cannot tell which.
"""

from __future__ import annotations

import numpy as np

from rodforce.solver.uncertainty.extremes import (
    checked_interval,
    dual_bounds,
    interval,
    lower_ends,
)

CHI2_1_95 = 3.841458820694124


def _directions_2d(count: int) -> np.ndarray:
    a = 2 * np.pi * np.arange(count) / count
    return np.stack([np.cos(a), np.sin(a)], 1)


def _directions_3d(count: int) -> np.ndarray:
    """A Fibonacci lattice of ``count`` unit vectors."""
    i = np.arange(count) + 0.5
    polar, turn = np.arccos(1 - 2 * i / count), np.pi * (1 + 5 ** 0.5) * i
    return np.stack([np.cos(turn) * np.sin(polar), np.sin(turn) * np.sin(polar),
                     np.cos(polar)], 1)


MAGNITUDE_DIRECTIONS = {2: _directions_2d(72), 3: _directions_3d(300)}
"""Unit directions over which the extremes of ``c·F`` bound those of ``|F|``."""
COVER_COS = {2: float(np.cos(np.deg2rad(2.5))), 3: float(np.cos(np.deg2rad(9.5)))}
"""cos of the largest angle from any unit vector to the nearest of those directions:
2.5° for 72 even ones; 8.9° measured for the 300-point lattice (200 000 random vectors),
taken as 9.5° (tests/solver/test_intervals.py checks the covering)."""

PRUNE_FROM = 48
"""More directions than this left by ``upper`` take the dual bounds (2D keeps a few)."""
NEAREST_FIRST = 24
"""Directions nearest the estimate solved before the dual bounds (the top was among them
on every 3D frame of ``benchmarks/speed.py`` looked at)."""


def magnitude_range(S, center, r2, c_hat, G, h, A=None, b=None, P=None, extra=0, *,
                    inside, also=None):
    """Range (lo, hi) of ``|F|`` over the profile set, ``F`` the leading ``d`` of the
    set's coordinates (``extra`` trailing ones, e.g. a position shift, are free).

    ``ĉ·F`` (``ĉ`` the estimate's direction) is |F| only along ĉ: where the set is long
    across ĉ (a tangential part the shape barely sees, two forces whose split it cannot
    tell) the true |F| lies far outside the range of ĉ·F. Over a convex set,
    ``min |F| = max_c min c·F`` (the distance to the origin, 0 if the set holds it) and
    ``max |F| = max_c max c·F`` over unit c. Over :data:`MAGNITUDE_DIRECTIONS` the
    second, divided by :data:`COVER_COS`, is an upper bound of the true maximum; the
    first (in 3D refined from the best of those directions, :func:`_nearest`) a lower
    bound of the true minimum: never narrower. A direction whose closed form fails on rounding
    takes the ellipsoid's own extremes (wider).

    Only directions that could matter are solved with the cuts: one whose uncut
    ellipsoid maximum is below ``|inside|`` (``inside``, a point of the set: the
    estimate) cannot hold the maximum, one along which ``inside`` lies below
    the uncut minimum along ĉ cannot raise the minimum; for a set small beside |F| that
    leaves a few directions around ĉ.

    ``also`` (C, d + extra), other objectives over the same set solved in the same
    batch: then a third result (C, 2), each one's [lo, hi] as
    :func:`interval` with ``each`` (nan where its closed form fails).
    """
    c_hat = np.asarray(c_hat, float)
    d = len(c_hat)
    P = np.linalg.inv(S) if P is None else np.asarray(P, float)
    inside = np.asarray(inside, float)
    grid = np.hstack([MAGNITUDE_DIRECTIONS[d], np.zeros((len(MAGNITUDE_DIRECTIONS[d]), extra))])
    one = np.r_[c_hat, np.zeros(extra)]
    # The uncut ellipsoid's half-extent along ĉ and along each grid direction.
    half = np.sqrt(max(r2, 0.0) * np.maximum(
        np.einsum("ca,ab,cb->c", np.vstack([one, grid]), P, np.vstack([one, grid])), 0.0))
    upper = grid @ center + half[1:]  # ≥ the cut maximum along each direction
    floor = one @ center - half[0]
    along = grid @ inside  # ≥ the cut minimum along each direction
    keep = (upper > np.linalg.norm(inside[:d])) | (along > floor)
    # Two passes over the kept directions, the second only over those that can still
    # matter: ĉ and the ones whose maximum can (``upper`` above the largest
    # ``along``, a floor of the top), then those whose minimum can still beat the best
    # minimum found (``along`` above it). A direction of neither pass contributes
    # ``upper`` to the top, which lies below it, as its own maximum would: the result
    # is that of solving every kept direction, at a tenth of the work where the set is
    # small beside |F|.
    margin = 1e-6 * (1.0 + float(np.max(np.abs(along), initial=0.0)))
    top_floor = float(np.max(along, initial=-np.inf)) - margin
    first = keep & (upper > top_floor)
    # Where the uncut ellipsoid is long in every direction (a barely observable tangential
    # part, as in 3D), ``upper`` keeps nearly all of them: then the ones nearest the
    # estimate are solved first, and the others only where a dual bound of their cut
    # maximum (extremes.dual_bounds) reaches the top found so far, or their minimum can
    # still beat the best one found. A direction dropped so cannot hold either end.
    dropped = np.zeros_like(first)
    later = np.zeros_like(first)
    if first.sum() > PRUNE_FROM and np.size(G):
        idx = np.flatnonzero(first)
        later[idx[np.argsort(-along[idx], kind="stable")[NEAREST_FIRST:]]] = True
        first &= ~later
    c = np.vstack([one, grid[first]])
    rest = np.zeros((0, len(one))) if also is None else np.asarray(also, float)
    lo, hi = interval(S, center, r2, np.vstack([c, rest]), G, h, A, b, P, each=True)
    others = np.stack([lo[len(c):], hi[len(c):]], 1)
    lo, hi = _with_ellipsoid_ends(lo[:len(c)], hi[:len(c)], c, center,
                                  np.r_[half[0], half[1:][first]])
    if later.any():
        top_now = float(np.max(hi[1:], initial=-np.inf))
        bound = np.full(len(grid), np.inf)
        bound[later] = dual_bounds(P, center, r2, grid[later], G, h, A, b)
        dropped = later & (bound < top_now - margin) & (along < float(np.max(lo)) - margin)
        later &= ~dropped
    second = (keep & ~first & ~dropped & (along > float(np.max(lo)) - margin)) | later
    if second.any():
        lo2, hi2 = interval(S, center, r2, grid[second], G, h, A, b, P, each=True)
        lo2, hi2 = _with_ellipsoid_ends(lo2, hi2, grid[second], center, half[1:][second])
        at = np.r_[0, 1 + np.flatnonzero(first), 1 + np.flatnonzero(second)]
        order = np.argsort(at, kind="stable")
        lo, hi = np.r_[lo, lo2][order], np.r_[hi, hi2][order]
        first = first | second
    keep = first
    c = np.vstack([one, grid[keep]])
    top = max(float(np.max(hi[1:], initial=-np.inf)),
              float(np.max(upper[~keep & ~dropped], initial=-np.inf)))
    lo_best = float(np.max(lo))
    # A grid direction beat ĉ: refine there (3D only; 2D's 5° steps lose little).
    if lo_best > 0.0 and int(np.argmax(lo)) > 0 and d == 3:
        lo_best = _nearest(S, center, r2, c[int(np.argmax(lo)), :d], lo_best, G, h, A, b, P,
                           extra)
    ends = max(lo_best, 0.0), max(top / COVER_COS[d], float(hi[0]), 0.0)
    return ends if also is None else (*ends, others)


def _with_ellipsoid_ends(lo, hi, c, center, half_c):
    """Each direction's (C, ·) ends ``lo``, ``hi`` from :func:`interval`, the
    ellipsoid's own extremes (half-extents ``half_c``) where either end's closed form
    failed on rounding."""
    bad = ~(np.isfinite(lo) & np.isfinite(hi))
    if bad.any():
        lo = np.where(bad, c @ center - half_c, lo)
        hi = np.where(bad, c @ center + half_c, hi)
    return lo, hi


_TURNS = 2 * np.pi * np.arange(8) / 8
_TURN_COS = np.array([np.cos(t) for t in _TURNS])  # each as a scalar, as _around took them
_TURN_SIN = np.array([np.sin(t) for t in _TURNS])


def _around(u: np.ndarray, radius: float) -> np.ndarray:
    """Sixteen unit directions (3D) at angles radius/2 and radius around ``u``: for each
    angle a and turn b, ``cos a u + sin a (cos b v + sin b w)`` with (u, v, w) orthonormal."""
    v = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
    v /= np.linalg.norm(v)
    w = np.cross(u, v)
    a = (0.5 * radius, radius)
    ca = np.repeat([np.cos(x) for x in a], 8)[:, None]
    sa = np.repeat([np.sin(x) for x in a], 8)[:, None]
    cb, sb = np.tile(_TURN_COS, 2)[:, None], np.tile(_TURN_SIN, 2)[:, None]
    return ca * u + sa * (cb * v + sb * w)


def _nearest(S, center, r2, u, value, G, h, A, b, P, extra, rounds=4):
    """The set's distance from 0, from below, refining the best direction ``u`` (3D).

    ``f(c) = min over the set of c·F`` is concave and positively homogeneous, so on the
    unit sphere where it is positive every local maximum is the global one (the
    distance): a pattern search with a shrinking radius climbs to it; every value it
    takes is a lower bound (weak duality), so it never overstates the lower end.
    """
    radius = np.deg2rad(19.0)  # twice the grid's covering angle
    rings: dict[float, tuple[np.ndarray, np.ndarray]] = {}  # around the current u
    for left in range(rounds, 0, -1):
        if radius not in rings:
            # Around a new u, the rings of every radius the remaining rounds could halve
            # down to, in one batch: each candidate's value is its own, so the search
            # takes the same path, with a call only where it moves.
            radii = [radius / 2.0**k for k in range(left)]
            cands = [_around(u, r) for r in radii]
            both = np.vstack(cands)
            lo_all = lower_ends(S, center, r2, np.hstack([both, np.zeros((len(both), extra))]),
                                G, h, A, b, P)
            lo_all = np.where(np.isfinite(lo_all), lo_all, -np.inf)
            rings = {r: (c, lo_all[i * len(c):(i + 1) * len(c)])
                     for i, (r, c) in enumerate(zip(radii, cands, strict=True))}
        cand, lo = rings[radius]
        j = int(np.argmax(lo))
        if lo[j] > value:
            u, value = cand[j], float(lo[j])
            rings = {}
        else:
            radius /= 2.0
    return value


MODEL_ERROR_FRACTION = 0.005
"""The linear model's own error on a force (95 %), as a fraction of the frame's largest
force. Noise-free simulator frames, known positions, free and known anchor (seed 901,
25 frames a family): the 95th percentile of |ΔF_k| / max_j |F_j| is 0.11 % (planar),
0.14 % (soft tip), 0.27 % (3D), 0.44 % (three forces) and 1.2 % (pre-shaped). Without
it a noise-free or nearly noise-free frame gets intervals of ±0.0x mN that miss the
truth by 0.1–1 mN. Taking it through the fit like noise instead (a fraction of the
predicted deflection times each force's standard error per mm) was tried: on two dead
loads along one line, noise-free, it called every force unidentifiable where the
errors were 1.3 % on average."""


def model_error_mN(magnitudes: np.ndarray) -> np.ndarray:
    """The model's own error on each magnitude (K,) mN, 95 %:
    ``MODEL_ERROR_FRACTION · max_j |F_j|`` (the error of one force leaks into the
    others through the shape they share)."""
    magnitudes = np.asarray(magnitudes, dtype=float)
    top = float(np.max(magnitudes)) if len(magnitudes) else 0.0
    return np.full(len(magnitudes), MODEL_ERROR_FRACTION * top)


def with_model_error(ranges: np.ndarray, magnitudes: np.ndarray,
                     model_mN: np.ndarray) -> np.ndarray:
    """Intervals (K, 2) mN widened by the model's own error ``model_mN`` (K,)
    (:func:`model_error_mN`): each half-width combined with it in quadrature, as
    independent errors add."""
    ranges = np.asarray(ranges, dtype=float)
    magnitudes = np.asarray(magnitudes, dtype=float)
    model = np.asarray(model_mN, dtype=float)
    below = np.sqrt(np.maximum(magnitudes - ranges[:, 0], 0.0) ** 2 + model ** 2)
    above = np.sqrt(np.maximum(ranges[:, 1] - magnitudes, 0.0) ** 2 + model ** 2)
    return np.stack([np.maximum(magnitudes - below, 0.0), magnitudes + above], 1)


def hull(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest intervals (K, 2) holding both ``a`` and ``b`` (K, 2)."""
    return np.stack([np.minimum(a[:, 0], b[:, 0]), np.maximum(a[:, 1], b[:, 1])], 1)


def free_estimate(H: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H⁻¹, H⁻¹ g) of normal equations (p, p), (p,): the unconstrained estimate and its
    covariance shape; a relative ridge of 1e-12 keeps a nearly unobservable tangential
    part finite."""
    n = len(g)
    ridge = 1e-12 * max(np.trace(H) / n, 1e-300)
    Hinv = np.linalg.pinv(H + ridge * np.eye(n))
    return Hinv, Hinv @ g


CORRELATION_LAG_MM = 20.0
"""Bartlett window of :func:`correlation_factor` along the wire (mm)."""


def correlation_factor(A: np.ndarray, residual: np.ndarray, H: np.ndarray, x_hat: np.ndarray,
                       n: int, d: int, spacing_mm: float,
                       lag_mm: float = CORRELATION_LAG_MM) -> float:
    """How much correlated residuals widen the magnitude intervals: a variance factor ≥ 1.

    The profile intervals assume white noise of variance σ̂². Smooth segmentation error
    and pixel quantization are correlated along the wire, and then
    ``Var x̂ = H⁻¹ (Aᵀ Σ A) H⁻¹`` exceeds ``σ̂² H⁻¹``. The meat ``Aᵀ Σ A`` is estimated
    by Newey–West, ``Σ_{|h|≤L} (1 − |h|/(L+1)) Σ_i u_i u_{i+h}ᵀ`` with ``u_i`` node i's
    score ``A_iᵀ r_i`` and a Bartlett window of ``lag_mm``; the factor is the largest over
    the forces of ``ĉᵀ V_kk ĉ / (σ̂² ĉᵀ (H⁻¹)_kk ĉ)`` along each force's estimated
    direction ``ĉ``, and at least 1 (white noise keeps its intervals). Measured on 147
    simulated forces (all five families, ``known``): coverage under a smooth 0.1 mm error
    68.7 % -> 93.9–97.3 % (windows of 7.5–22 mm), white 0.1 mm noise unchanged (95.9 %).

    Parameters
    ----------
    A : ndarray, shape (n*d, K*d)
        The fit's design with the nuisance projected out (rows node-major).
    residual : ndarray, shape (n*d,)
        Its residual (mm).
    H : ndarray, shape (K*d, K*d)
        ``AᵀA``.
    x_hat : ndarray, shape (K*d,)
        The estimate (mN).
    n, d : nodes and dimension; spacing_mm : the nodes' spacing along s (mm).
    """
    K = len(x_hat) // d if d else 0
    if K == 0 or n < 3:
        return 1.0
    U = (A * residual[:, None]).reshape(n, d, -1).sum(axis=1)  # (n, K*d)
    lag = int(min(max(round(lag_mm / max(spacing_mm, 1e-9)), 1), n - 1))
    meat = U.T @ U
    for h in range(1, lag + 1):
        c = U[h:].T @ U[:-h]
        meat += (1.0 - h / (lag + 1)) * (c + c.T)
    Hi = np.linalg.pinv(H)
    V = Hi @ meat @ Hi
    dof = max(n * d - len(x_hat), 1)
    sigma2 = float(residual @ residual) / dof
    if sigma2 <= 0:
        return 1.0
    best = 1.0
    for k in range(K):
        f = x_hat[k * d:(k + 1) * d]
        norm = float(np.linalg.norm(f))
        if norm == 0:
            continue
        c = f / norm
        blk = slice(k * d, (k + 1) * d)
        white = sigma2 * float(c @ Hi[blk, blk] @ c)
        if white > 0:
            best = max(best, float(c @ V[blk, blk] @ c) / white)
    return best


def magnitude_intervals(
    H: np.ndarray,
    g: np.ndarray,
    x_hat: np.ndarray,
    sigma2: float,
    rows_for: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
) -> np.ndarray:
    """95 % magnitude intervals (K, 2) in mN, [lo, hi] per force: the range of |F_k|
    over its profile set (:func:`magnitude_range`).

    Parameters
    ----------
    H, g : the reduced normal equations, (K*d + m, K*d + m) and (K*d + m,); the last m
        unknowns (e.g. position shifts, :func:`position_augmented`) are profiled out
        unconstrained
    x_hat : constrained estimate (K*d,) mN
    sigma2 : residual noise variance (mm²)
    rows_for : per force, (G, h, A, b) of its own constraints on its (d,) block.
    """
    K = len(rows_for)
    if K == 0:
        return np.zeros((0, 2))
    d = len(x_hat) // K
    Hinv, x_free = free_estimate(H, g)
    out = np.empty((K, 2))
    for k in range(K):
        f_hat = x_hat[k * d:(k + 1) * d]
        nrm = np.linalg.norm(f_hat)
        c = f_hat / nrm if nrm > 0 else np.eye(d)[0]
        S, center, r2, P = profile_set(Hinv, x_free, np.arange(k * d, (k + 1) * d), f_hat,
                                       sigma2)
        out[k] = magnitude_range(S, center, r2, c, *rows_for[k], P=P, inside=f_hat)
    return out


def profile_set(Hinv, x_free, idx, z_hat, sigma2):
    """The profile set of the unknowns ``idx`` (all others profiled out) as an ellipsoid
    ``(z − z̃)ᵀ S (z − z̃) ≤ r²`` with ``S = ((H⁻¹)_idx)⁻¹``, ``z̃`` the unconstrained
    estimate and ``r² = q + χ²₁(0.95) σ²``, ``q`` the excess of the constrained estimate
    ``z_hat`` (so the set holds it). Returns (S, z̃, r², P = S⁻¹)."""
    P = Hinv[np.ix_(idx, idx)]
    P = 0.5 * (P + P.T)
    S = np.linalg.pinv(P)
    S = 0.5 * (S + S.T)
    e = z_hat - x_free[idx]
    return S, x_free[idx], float(e @ S @ e + CHI2_1_95 * sigma2), P


def block_interval(Hinv, x_free, idx, z_hat, sigma2, c, G, h, A=None, b=None):
    """Range of ``c·z`` over the profile set of the unknowns ``idx``
    (:func:`profile_set`), cut by the block's rows ``G z ≤ h``, ``A z = b``. ``c``
    (len(idx),) or (C, len(idx)), as :func:`checked_interval`."""
    S, center, r2, P = profile_set(Hinv, x_free, idx, z_hat, sigma2)
    return checked_interval(S, center, r2, c, G, h, A, b, P=P)


def position_augmented(
    Ar: np.ndarray, yr: np.ndarray, Jr: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Normal equations (H, g) of the forces and a shift of each contact position.

    When the positions were estimated too, the information about a force must be
    taken with its position profiled out: two close forces pushing opposite ways (a
    couple) trade magnitude for spacing almost freely, and intervals at fixed positions
    then claim ±1 mN where the error is tens of mN. The shape is linearized in the
    shifts around the fit: ``p ≈ A F + J δs``.

    Parameters
    ----------
    Ar : ndarray, shape (n*d, K*d)
        Projected design at the fitted positions (mm/mN).
    yr : ndarray, shape (n*d,)
        Projected data (mm).
    Jr : ndarray, shape (n*d, K)
        Projected ∂p/∂s̃ at the fitted forces (mm/mm), ``RodModel.position_jacobian_s``.
    """
    X = np.hstack([Ar, Jr])
    return X.T @ X, X.T @ yr
