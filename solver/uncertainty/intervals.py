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
set is never empty). The interval of the magnitude is the range of ``ĉ·F_k`` over that
set, with ``ĉ`` the direction of the estimate. The extremes of a linear function over
an ellipsoid cut by at most three half-spaces are found exactly by enumerating which
half-spaces are active (closed form for each).
"""

from __future__ import annotations

import itertools

import numpy as np

CHI2_1_95 = 3.841458820694124
# Active rows whose angles have a squared sine below this are dependent: the point they
# define is reached by a smaller active set, and solving for it only amplifies rounding.
DEPENDENT_SIN2 = 1e-16


def _extremes(P, S, x0, r2, c, N, b):
    """argmax cᵢᵀx over {(x−x0)ᵀS(x−x0) ≤ r², N_i x = b_i} for a batch of objectives
    and active sets.

    Closed form with P = S⁻¹: on the slice the ellipsoid's centre is
    ``x_c = x0 + P Nᵀ (N P Nᵀ)⁻¹ (b − N x0)``, its squared radius
    ``ρ² = r² − (b − N x0)ᵀ (N P Nᵀ)⁻¹ (b − N x0)``, and the extreme
    ``x_c + √(ρ²/q) P_N c`` with ``P_N = P − P Nᵀ (N P Nᵀ)⁻¹ N P``, ``q = cᵀ P_N c``.

    Parameters
    ----------
    P, S : (d, d) the ellipsoid's shape S and its inverse P; x0 : (d,) centre; r2 : radius²
    c : (C, d) objectives; N : (C, m, d) active rows, m ≥ 1; b : (C, m) their bounds.

    Returns
    -------
    x : (C, d) the extremes; ok : (C,) False where the slice is empty or the rows of
    N are dependent (the same point is then reached by a smaller active set).

    With m = d the slice is the vertex ``N⁻¹ b``, solved directly and tested with S:
    through P the vertex of an elongated ellipsoid (a barely observable tangential
    part, cond P ~ 1e4, P ~ 1e11) came out 1e-3 mN off the cone's apex.
    """
    C, m, d = N.shape
    if m == d:
        NNt = N @ N.transpose(0, 2, 1)
        ok = np.linalg.det(NNt) > DEPENDENT_SIN2 * np.prod(np.einsum("cmm->cm", NNt), axis=1)
        N = np.where(ok[:, None, None], N, np.eye(d))
        try:
            x = np.linalg.solve(N, b[..., None])[..., 0]
        except np.linalg.LinAlgError:  # rounding hid an exact dependence: one at a time
            x = np.zeros((C, d))
            for i in range(C):
                try:
                    x[i] = np.linalg.solve(N[i], b[i])
                except np.linalg.LinAlgError:
                    ok[i] = False
        e = x - x0
        ok &= np.einsum("ca,ab,cb->c", e, S, e) <= r2 * (1 + 1e-9) + 1e-12
        return x, ok
    NNt = N @ N.transpose(0, 2, 1)
    rows2 = np.prod(np.einsum("cmm->cm", NNt), axis=1)
    # det(N Nᵀ) / Π‖n_i‖² is the squared sine of the rows' angles (1 for one row).
    ok = np.linalg.det(NNt) > DEPENDENT_SIN2 * rows2 if m > 1 else rows2 > 0
    PNt = P @ N.transpose(0, 2, 1)  # (C, d, m)
    NPN = N @ PNt
    # A row along a direction the ellipsoid has no extent in (singular P) is left to
    # the smaller active sets, like dependent rows.
    diag = np.einsum("cmm->cm", NPN)
    ok &= np.all(diag > 1e-14 * max(float(np.trace(P)), 1e-300) * np.einsum("cmm->cm", NNt),
                 axis=1)
    if m > 1:
        ok &= np.linalg.det(NPN) > DEPENDENT_SIN2 * np.prod(np.maximum(diag, 1e-300), axis=1)
    NPN = NPN + (~ok)[:, None, None] * np.eye(m)  # excluded rows: any regular matrix
    res = b - N @ x0
    Pc = c @ P  # (C, d), P symmetric
    sol = np.linalg.solve(NPN, np.stack([res, np.einsum("cmd,cd->cm", N, Pc)], 2))
    xc = x0 + (PNt @ sol[..., :1])[..., 0]
    rr = r2 - np.sum(res * sol[..., 0], axis=1)
    PNc = Pc - (PNt @ sol[..., 1:])[..., 0]
    q = np.sum(PNc * c, axis=1)
    live = q > 1e-12 * np.maximum(np.sum(c * Pc, axis=1), 1e-300)
    step = np.where(live, np.sqrt(np.maximum(rr, 0.0) / np.where(live, q, 1.0)), 0.0)
    ok &= rr >= -(1e-9 * r2 + 1e-12)
    x = xc + step[:, None] * PNc
    # Through an elongated P (a barely observable tangential part, P ~ 1e11) rounding
    # leaves the active rows violated by ~1e-3 (seen at the cone's apex line once the
    # position shift is a coordinate); put x back on them (Euclidean projection).
    viol = np.einsum("cmd,cd->cm", N, x) - b
    NNt_ok = NNt + (~ok)[:, None, None] * np.eye(m)
    x -= np.einsum("cmd,cm->cd", N, np.linalg.solve(NNt_ok, viol[..., None])[..., 0])
    return x, ok


def interval(S, center, r2, c, G, h, A=None, b=None, P=None):
    """Range (lo, hi) of cᵀx over the ellipsoid {(x−center)ᵀS(x−center) ≤ r2},
    ``G x ≤ h`` and ``A x = b``. Returns (nan, nan) when the set is empty.

    ``c`` (d,) gives two floats; ``c`` (C, d), several objectives over the same set,
    gives two arrays (C,), all ends solved in the same batches. ``P`` = S⁻¹ (the
    covariance-like shape) may be given instead of inverting S: it is all the closed
    form needs, and stays defined where S is singular.

    Exact: the extreme of a linear function over the ellipsoid cut by at most d of
    the half-spaces is reached with some subset of them active; every subset is
    solved in closed form (:func:`_extremes`, every end and all subsets of one size
    in one batch) and the best feasible one kept.
    """
    d = len(center)
    c = np.asarray(c, float)
    single = c.ndim == 1
    c = c.reshape(-1, d)
    A = np.zeros((0, d)) if A is None else np.asarray(A, float).reshape(-1, d)
    b = np.zeros(0) if b is None else np.asarray(b, float).reshape(-1)
    G = np.asarray(G, float).reshape(-1, d)
    h = np.asarray(h, float).reshape(-1)
    tol = 1e-7 * (1 + np.abs(center).max())
    P = np.linalg.inv(S) if P is None else np.asarray(P, float)
    P = 0.5 * (P + P.T)
    ends = np.concatenate([c, -c])  # maximize each: the his, then minus the los
    best = np.full(len(ends), -np.inf)
    todo = np.arange(len(ends))
    for m in range(0, min(len(G), d) + 1):
        if len(A) + m > d or len(todo) == 0:
            break  # more independent equalities than unknowns, or every end found
        combos = list(itertools.combinations(range(len(G)), m))
        act = np.array(combos, int).reshape(len(combos), m)
        which = np.repeat(todo, len(act))  # (C,) index of the end
        cs = ends[which]
        if len(A) + m == 0:
            Pc = cs @ P
            q = np.sum(Pc * cs, axis=1)
            x = center + np.sqrt(r2 / np.where(q > 0, q, 1.0))[:, None] * Pc * (q > 0)[:, None]
            ok = np.ones(len(cs), bool)
        else:
            act = np.tile(act, (len(todo), 1))
            N = np.concatenate([np.broadcast_to(A, (len(act),) + A.shape), G[act]], 1)
            rhs = np.concatenate([np.broadcast_to(b, (len(act), len(b))), h[act]], 1)
            x, ok = _extremes(P, S, center, r2, cs, N, rhs)
        if len(G):
            ok &= np.all(x @ G.T - h <= tol, axis=1)
        val = np.where(ok, np.sum(x * cs, axis=1), -np.inf)
        np.maximum.at(best, which, val)
        if m == 0:  # an end whose ellipsoid extreme is feasible is optimal there
            todo = np.flatnonzero(~np.isfinite(best))
    hi, lo = best[:len(c)], -best[len(c):]
    if not (np.all(np.isfinite(hi)) and np.all(np.isfinite(lo))):
        lo, hi = np.full(len(c), np.nan), np.full(len(c), np.nan)
    if single:
        return float(lo[0]), float(hi[0])
    return lo, hi


def checked_interval(S, center, r2, c, G, h, A=None, b=None, P=None):
    """:func:`interval`, and where its closed form fails on rounding (the set is never
    empty where the callers use it: the estimate lies in it), the same extremes from a
    conic solver (CVXPY + Clarabel), or failing that the ellipsoid's own extremes with
    the constraints left out: wider, never narrower, and never the point estimate."""
    lo, hi = interval(S, center, r2, c, G, h, A, b, P)
    if np.all(np.isfinite(lo)):
        return lo, hi
    import cvxpy as cp

    single = np.ndim(c) == 1
    C = np.asarray(c, float).reshape(-1, len(center))
    P = np.linalg.inv(S) if P is None else np.asarray(P, float)
    w, V = np.linalg.eigh(0.5 * (P + P.T))
    L = V * np.sqrt(np.maximum(w, 0.0))  # x = center + L u, |u| ≤ √r2
    u = cp.Variable(len(center))
    x = center + L @ u
    cons = [cp.norm(u) <= np.sqrt(max(r2, 0.0))]
    if np.size(G):
        cons.append(np.asarray(G, float).reshape(-1, len(center)) @ x <= np.ravel(h))
    if A is not None and np.size(A):
        cons.append(np.asarray(A, float).reshape(-1, len(center)) @ x == np.ravel(b))
    lo, hi = np.empty(len(C)), np.empty(len(C))
    for i, ci in enumerate(C):
        ends = []
        for sense in (cp.Minimize, cp.Maximize):
            prob = cp.Problem(sense(ci @ x), cons)
            try:
                prob.solve(solver=cp.CLARABEL)
            except cp.error.SolverError:
                pass
            ends.append(prob.value if prob.status == "optimal" else np.nan)
        if not np.all(np.isfinite(ends)):
            half = np.sqrt(max(r2, 0.0) * max(float(ci @ P @ ci), 0.0))
            ends = [ci @ center - half, ci @ center + half]
        lo[i], hi[i] = ends
    return (float(lo[0]), float(hi[0])) if single else (lo, hi)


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
    """95 % magnitude intervals (K, 2) in mN, [lo, hi] per force.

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
        lo, hi = block_interval(Hinv, x_free, np.arange(k * d, (k + 1) * d), f_hat, sigma2,
                                c, *rows_for[k])
        out[k] = (max(lo, 0.0), max(hi, 0.0))
    return out


def block_interval(Hinv, x_free, idx, z_hat, sigma2, c, G, h, A=None, b=None):
    """Range of ``c·z`` over the profile set of the unknowns ``idx`` (all others
    profiled out): ``(z − z̃)ᵀ S (z − z̃) ≤ q + χ²₁(0.95) σ²`` with ``S = ((H⁻¹)_idx)⁻¹``,
    ``z̃`` the unconstrained estimate and ``q`` the excess of the constrained one
    ``z_hat`` (so the set holds it), cut by the block's rows ``G z ≤ h``, ``A z = b``.
    ``c`` (len(idx),) or (C, len(idx)), as :func:`checked_interval`."""
    P = Hinv[np.ix_(idx, idx)]
    P = 0.5 * (P + P.T)
    S = np.linalg.pinv(P)
    S = 0.5 * (S + S.T)
    e = z_hat - x_free[idx]
    return checked_interval(S, x_free[idx], e @ S @ e + CHI2_1_95 * sigma2, c, G, h, A, b,
                            P=P)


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
