"""Extremes of linear functions over an ellipsoid cut by half-spaces and equalities.

The profile sets of :mod:`rodforce.solver.uncertainty.intervals` are ellipsoids
``{(x − x0)ᵀ S (x − x0) ≤ r²}`` cut by a force's friction cone and sliding rule
(``G x ≤ h``, ``A x = b``). The range of ``c·x`` over such a set is found exactly
(:func:`interval`): the extreme is reached with some subset of the half-spaces active,
and for each subset the slice's extreme has a closed form (:func:`_extremes`); every
subset of every size is solved, batched, and the best feasible candidate kept.
:func:`dual_bounds` bounds the maximum from above more cheaply (weak duality), to leave
out the directions that cannot matter.
"""

from __future__ import annotations

import itertools

import numpy as np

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


def interval(S, center, r2, c, G, h, A=None, b=None, P=None, each=False):
    """Range (lo, hi) of cᵀx over the ellipsoid {(x−center)ᵀS(x−center) ≤ r2},
    ``G x ≤ h`` and ``A x = b``. Returns (nan, nan) when the set is empty; with several
    objectives every end is nan when one fails, unless ``each`` (then only that one).

    ``c`` (d,) gives two floats; ``c`` (C, d), several objectives over the same set,
    gives two arrays (C,), all ends solved in the same batches. ``P`` = S⁻¹ (the
    covariance-like shape) may be given instead of inverting S: it is all the closed
    form needs, and stays defined where S is singular.

    Exact: the extreme of a linear function over the ellipsoid cut by at most d of
    the half-spaces is reached with some subset of them active; every subset is
    solved in closed form (:func:`_extremes`, every end and all subsets of one size
    in one batch) and the best feasible one kept.
    """
    single = np.ndim(c) == 1
    c, S, center, G, h, A, b, P, tol = _prepared(S, center, c, G, h, A, b, P)
    # maximize each: the his, then minus the los
    best = _maxima(P, S, center, r2, np.concatenate([c, -c]), G, h, A, b, tol)
    hi, lo = best[:len(c)], -best[len(c):]
    if each:
        return np.where(np.isfinite(lo), lo, np.nan), np.where(np.isfinite(hi), hi, np.nan)
    if not (np.all(np.isfinite(hi)) and np.all(np.isfinite(lo))):
        lo, hi = np.full(len(c), np.nan), np.full(len(c), np.nan)
    if single:
        return float(lo[0]), float(hi[0])
    return lo, hi


def _rows(d, G, h, A, b):
    """The cuts as arrays: G (g, d), h (g,), A (a, d), b (a,), empty where none."""
    A = np.zeros((0, d)) if A is None else np.asarray(A, float).reshape(-1, d)
    b = np.zeros(0) if b is None else np.asarray(b, float).reshape(-1)
    return (np.asarray(G, float).reshape(-1, d), np.asarray(h, float).reshape(-1), A, b)


def _prepared(S, center, c, G, h, A, b, P):
    """:func:`interval`'s arguments as arrays: c (C, d), the rows, P = S⁻¹ made
    symmetric, and the feasibility tolerance."""
    d = len(center)
    c = np.asarray(c, float).reshape(-1, d)
    G, h, A, b = _rows(d, G, h, A, b)
    tol = 1e-7 * (1 + np.abs(center).max())
    P = np.linalg.inv(S) if P is None else np.asarray(P, float)
    P = 0.5 * (P + P.T)
    return c, S, center, G, h, A, b, P, tol


def _maxima(P, S, center, r2, ends, G, h, A, b, tol):
    """max ``ends[e]·x`` over the cut ellipsoid for each objective (E,), −inf where no
    subset gives a feasible point: every subset of every size in closed form
    (:func:`_extremes`), all objectives and subsets of one size in one batch. Each
    objective's value is its own (the batch is elementwise), whatever else is solved
    with it."""
    d = len(center)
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
    return best


def lower_ends(S, center, r2, c, G, h, A=None, b=None, P=None):
    """The lower ends only of :func:`interval` with ``each`` (C,): the same numbers,
    for half the work."""
    c, S, center, G, h, A, b, P, tol = _prepared(S, center, c, G, h, A, b, P)
    lo = -_maxima(P, S, center, r2, -c, G, h, A, b, tol)
    return np.where(np.isfinite(lo), lo, np.nan)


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


DUAL_SWEEPS = 2
"""Coordinate sweeps of :func:`dual_bounds` (on 3D frames two left the bound within 1e-12
of the cut maximum for all but a few directions)."""


def dual_bounds(P, center, r2, dirs, G, h, A, b) -> np.ndarray:
    """Upper bounds (C,) of max ``d·x`` over the ellipsoid ``(x − center)ᵀ P⁻¹ (x −
    center) ≤ r2`` cut by ``G x ≤ h``, ``A x = b``, for each direction d of ``dirs``.

    Weak duality: for any λ ≥ 0 (and any ν) the Lagrangian's maximum over the ellipsoid,
    ``φ(λ, ν) = q·center + √(r2 qᵀ P q) + λ·h + ν·b`` with ``q = d − Gᵀλ − Aᵀν``, bounds
    the cut maximum from above. Coordinate descent lowers it, batched over the directions:
    along one multiplier φ is ``φ₀ + βα + √(r2 (A₀ − 2B₀α + C₀α²))``, whose minimum is
    ``α = (B₀ − β √((C₀A₀ − B₀²)/κ)) / C₀`` with ``κ = r2 C₀ − β²`` (where κ ≤ 0 it falls
    all the way to the bound λ = 0), clipped to λ ≥ 0. Every value taken is a valid bound
    and the least is returned, widened by its own rounding. Only which directions are
    solved depends on it.
    """
    G, h, A, b = _rows(dirs.shape[1], G, h, A, b)
    M = np.vstack([G, A])
    rhs = np.r_[h, b]
    ng = len(G)
    z = np.zeros((len(dirs), len(M)))
    q = np.array(dirs, float)
    MPM = np.einsum("jd,jd->j", M @ P, M)
    Mc = M @ center

    def value(q: np.ndarray, z: np.ndarray, Pq: np.ndarray) -> np.ndarray:
        s = np.sqrt(r2 * np.maximum(np.einsum("cd,cd->c", q, Pq), 0.0))
        lin = q @ center + z @ rhs
        return lin + s + 1e-9 * (np.abs(q) @ np.abs(center) + s + np.abs(z) @ np.abs(rhs))

    Pq = q @ P
    best = value(q, z, Pq)
    for _ in range(DUAL_SWEEPS):
        for j in range(len(M)):
            A0 = np.maximum(np.einsum("cd,cd->c", q, Pq), 0.0)
            B0 = Pq @ M[j]
            beta = rhs[j] - Mc[j]
            kappa = r2 * MPM[j] - beta * beta
            if MPM[j] > 0 and kappa > 0:
                disc = np.maximum(MPM[j] * A0 - B0 * B0, 0.0)
                alpha = (B0 - beta * np.sqrt(disc / kappa)) / MPM[j]
            elif j < ng and beta > 0:
                alpha = np.full(len(q), -np.inf)  # down to λ = 0
            else:
                alpha = np.zeros(len(q))
            if j < ng:
                alpha = np.maximum(alpha, -z[:, j])
            alpha = np.where(np.isfinite(alpha), alpha, 0.0)
            z[:, j] += alpha
            q -= alpha[:, None] * M[j]
            Pq = q @ P
            best = np.minimum(best, value(q, z, Pq))
    return best
