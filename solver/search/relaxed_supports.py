"""The support search of method ``convex``: relaxation -> the best support of each size.

The relaxation (:mod:`rodforce.solver.search.relaxation`) marks where forces are; this module turns
its
active candidates into, for every allowed number of forces K, a start for the
continuous polish (:mod:`rodforce.solver.fit.gauss_newton`). Three stages, each for a failure seen
on simulated three-force frames:

1. **Grid search with normal forces** (:class:`PairSearch`): starts from the
   relaxation's runs, improved by single-force exchange (cheap, vectorized) and then by
   moving *two forces at once*. One force at a time stalls where two must move
   together: at 0.02 mm noise the relaxation can merge two contacts ~10 mm apart
   into one run, and the support it seeds (one force between them, one elsewhere)
   cannot be repaired by single moves.
2. **Friction-constrained choice.** Normal forces are only a proxy: with μ ≤ 0.3 and
   forces of hundreds of mN, a support a few mm off can absorb a missing tangential
   part better than the true one (on noise-free frames the exchange walked away from
   the true support to ones whose friction-constrained residual was 4–1500 times the
   truth's). The grid candidates are therefore compared by their exact friction- and
   sliding-constrained residual (:func:`rodforce.solver.fit.batch_friction.constrained_fits`).
3. **Continuous starts** (:func:`polish_starts`): snapped to a 1 mm grid, the best
   support can lie several mm from a force the relaxation placed within 0.1 mm (its
   neighbours are off-grid too), and the polish's few Gauss–Newton steps do not walk
   that back. The chosen support (refined off the grid), the same with its forces
   moved onto the runs they lie on, and the best run combinations at the runs' own
   strength-weighted positions are scored exactly on the model, and the polish starts
   from the best.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from rodforce.constraints import ConstraintSet
from rodforce.solver.fit.batch_friction import constrained_fits
from rodforce.solver.model.design import grid_design
from rodforce.solver.model.grid import GridSystem, NormalSearch
from rodforce.solver.model.rod import Linearization, RodModel
from rodforce.solver.search.relaxation import Relaxation

ACTIVE_REL = 1e-3
START_PER_COUNT = 2
PAIR_REACH_MM = 10.0
"""Reach of the local force of a pair move (mm; at least one grid pitch): contacts about
this close are the ones the relaxation merges."""
RUN_SNAP = 2.5
"""A grid force within this many grid pitches of a relaxation run is also tried at the
run's own (sub-grid, strength-weighted) position."""


@dataclass
class Run:
    """A run of active candidates: position (mm), strength (mm), summed force (d,) mN."""

    s_mm: float
    strength_mm: float
    force_mN: np.ndarray


@dataclass
class GridSupport:
    """The search's result for one size K.

    Attributes
    ----------
    s_mm : (K,) mm, the grid support refined off the grid (parabola per force).
    idx : (K,) int, grid indices of the support.
    run_starts : (J, K) mm, the run combinations the search started from, at the
        runs' own positions.
    """

    s_mm: np.ndarray
    idx: np.ndarray
    run_starts: np.ndarray


def clusters(relax: Relaxation, s_mm: np.ndarray) -> list[Run]:
    """Runs of adjacent active candidates, strongest first."""
    st = relax.strength_mm
    if st.max(initial=0.0) <= 0:
        return []
    active = np.flatnonzero(st > ACTIVE_REL * st.max())
    pitch = np.median(np.diff(s_mm)) if len(s_mm) > 1 else 1.0
    groups, cur = [], [active[0]]
    for j in active[1:]:
        if s_mm[j] - s_mm[cur[-1]] <= 1.5 * pitch:
            cur.append(j)
        else:
            groups.append(cur)
            cur = [j]
    groups.append(cur)
    out = [Run(float(np.average(s_mm[g], weights=st[g])), float(st[g].sum()),
               relax.forces_mN[g].sum(0)) for g in groups]
    return sorted(out, key=lambda r: -r.strength_mm)


def nearest(gs: GridSystem, s: np.ndarray) -> np.ndarray:
    """Grid indices (K,) nearest to positions ``s`` (K,) mm."""
    return np.abs(gs.s_mm[None, :] - np.asarray(s)[:, None]).argmin(axis=1)


def _pair_gain_2(Di: np.ndarray, Dj: np.ndarray, C: np.ndarray, ri: np.ndarray,
                 rj: np.ndarray) -> np.ndarray:
    """Residual drop (R, M) of two 2-component forces at candidates i (R rows) and j
    (all M): diagonal Gram blocks Di (R, 2, 2), Dj (M, 2, 2), cross blocks C
    (R, 2, M, 2), right-hand sides ri (R, 2), rj (M, 2). Eliminates i, then j given i;
    element-wise 2×2 algebra (three times faster than batched einsum/solve here)."""
    d00, d01, d11 = Di[:, 0, 0], Di[:, 0, 1], Di[:, 1, 1]
    det = d00 * d11 - d01 * d01
    det = np.where(det > 1e-9 * np.abs(d00 * d11), det, np.inf)
    a00, a01, a11 = (d11 / det)[:, None], (-d01 / det)[:, None], (d00 / det)[:, None]
    t0 = a00[:, 0] * ri[:, 0] + a01[:, 0] * ri[:, 1]  # Di⁻¹ ri
    t1 = a01[:, 0] * ri[:, 0] + a11[:, 0] * ri[:, 1]
    c00, c01, c10, c11 = C[:, 0, :, 0], C[:, 0, :, 1], C[:, 1, :, 0], C[:, 1, :, 1]
    u0 = rj[None, :, 0] - (c00 * t0[:, None] + c10 * t1[:, None])
    u1 = rj[None, :, 1] - (c01 * t0[:, None] + c11 * t1[:, None])
    x00, x01 = a00 * c00 + a01 * c10, a00 * c01 + a01 * c11
    x10, x11 = a01 * c00 + a11 * c10, a01 * c01 + a11 * c11
    s00 = Dj[None, :, 0, 0] - (c00 * x00 + c10 * x10)
    s01 = Dj[None, :, 0, 1] - (c00 * x01 + c10 * x11)
    s10 = Dj[None, :, 1, 0] - (c01 * x00 + c11 * x10)
    s11 = Dj[None, :, 1, 1] - (c01 * x01 + c11 * x11)
    det2 = s00 * s11 - s01 * s10
    quad = s11 * u0 * u0 - (s01 + s10) * u0 * u1 + s00 * u1 * u1
    second = np.divide(quad, det2, out=np.zeros_like(det2), where=det2 > 1e-9 * np.abs(s00 * s11))
    return (ri[:, 0] * t0 + ri[:, 1] * t1)[:, None] + second


class PairSearch(NormalSearch):
    """:class:`rodforce.solver.model.grid.NormalSearch` plus moves of two forces at once.

    Moving one force at a time stalls where two forces must move together: when the
    relaxation merges two nearby contacts into one run, the support it seeds has one
    force between them and one elsewhere, and neither can move alone without raising
    the residual. :meth:`pair_profile` scores all placements of two forces (the first
    among given rows) given the others in one vectorized pass: a Schur complement on
    the others, then a closed-form 2q×2q solve per pair of candidates.
    """

    def __init__(self, gs: GridSystem, spacing_mm: float):
        super().__init__(gs, spacing_mm)
        self._profiles: dict[bytes, np.ndarray] = {}

    def add_profile(self, idx: np.ndarray) -> np.ndarray:
        """:meth:`NormalSearch.add_profile`, memoized (read-only result): the exchange's
        last sweep, :meth:`refine` and the next size's start ask for the same supports
        (40 % of the calls on the benchmark frames)."""
        key = np.asarray(idx, dtype=np.int64).tobytes()
        prof = self._profiles.get(key)
        if prof is None:
            prof = super().add_profile(idx)
            prof.flags.writeable = False
            self._profiles[key] = prof
        return prof

    def fits(self, supports: np.ndarray) -> np.ndarray:
        """Normal-force residuals (B,) mm² of supports (B, K) at once (to rank starts)."""
        idx = np.asarray(supports, dtype=int)
        B, K = idx.shape
        q = self.q
        H = self.Hn[idx[:, :, None], :, idx[:, None, :], :]  # (B, K, K, q, q)
        H = H.transpose(0, 1, 3, 2, 4).reshape(B, K * q, K * q)
        g = self.gn[idx].reshape(B, K * q)
        ridge = 1e-12 * np.trace(H, axis1=1, axis2=2)[:, None, None] * np.eye(K * q)
        x = np.linalg.solve(H + ridge, g[..., None])[..., 0]
        return self.gs.yy - np.einsum("bk,bk->b", g, x)

    def pair_profile(self, others: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Residual (R, M) mm² of ``others`` plus normal forces at candidates
        ``rows[r]`` and j; ``inf`` where the spacing rule forbids the pair (i = j too).

        One Schur complement on the others, then a closed-form 2q×2q solve per pair.
        """
        gs, q = self.gs, self.q
        M, R = gs.M, len(rows)
        others, rows = np.asarray(others, dtype=int), np.asarray(rows, dtype=int)
        Hrow = self.Hn[rows].reshape(R * q, M * q)
        Djj = self.Hn[np.arange(M), :, np.arange(M), :]  # (M, q, q)
        if len(others):
            Hoo, go = self._blocks(others)
            Hoj = self.Hn[others].reshape(len(others) * q, M, q)
            sol = np.linalg.lstsq(Hoo, np.concatenate(
                [go[:, None], Hoj.reshape(len(others) * q, -1)], 1), rcond=None)[0]
            w_g, w_j = sol[:, 0], sol[:, 1:].reshape(len(others) * q, M, q)
            rss_o = gs.yy - go @ w_g
            r = self.gn - np.einsum("omq,o->mq", Hoj, w_g)
            Djj = Djj - np.einsum("omq,omr->mqr", Hoj, w_j)
            Hrow = Hrow - Hoj[:, rows].reshape(-1, R * q).T @ w_j.reshape(-1, M * q)
        else:
            rss_o, r = gs.yy, self.gn
        C = Hrow.reshape(R, q, M, q)
        if q == 1:
            a, b, x = Djj[:, 0, 0], C[:, 0, :, 0], r[:, 0]
            ai, xi = a[rows][:, None], x[rows][:, None]
            aa = ai * a[None, :]
            det = aa - b * b
            quad = xi * xi * a[None, :] + ai * (x * x)[None, :] - 2.0 * b * xi * x[None, :]
            gain = np.divide(quad, det, out=np.zeros_like(det), where=det > 1e-9 * aa)
        else:  # q = 2 (3D)
            gain = _pair_gain_2(Djj[rows], Djj, C, r[rows], r)
        s = gs.s_mm
        out = rss_o - np.maximum(gain, 0.0)
        close = np.abs(s[rows][:, None] - s[None, :]) < self.spacing - 1e-9
        close[np.arange(R), rows] = True
        out[close] = np.inf
        for j in others:
            near = np.abs(s - s[j]) < self.spacing - 1e-9
            out[near[rows], :] = np.inf
            out[:, near] = np.inf
        return out

    def pair_exchange(
        self, idx: np.ndarray, best: float | None = None, max_moves: int = 8
    ) -> tuple[np.ndarray, float]:
        """Joint moves of two forces: one to within :data:`PAIR_REACH_MM` of where
        either is, the other anywhere (the move that splits a merged run: one force
        shifts to one of the two contacts, the other jumps to the second). Cycles over
        the pairs, each accepted move followed by a single-force exchange
        (:meth:`exchange`), until every pair has been tried since the last change.
        ``idx`` should come out of :meth:`exchange`, with its residual ``best`` (mm²).
        Returns sorted indices (K,) and the residual (mm²)."""
        if best is None:
            idx, best = self.exchange(idx)
        idx = np.sort(np.asarray(idx, dtype=int))
        s = self.gs.s_mm
        reach = max(PAIR_REACH_MM, float(np.median(np.diff(s))) if len(s) > 1 else 0.0)
        pairs = list(itertools.combinations(range(len(idx)), 2))
        quiet, turn, moves = 0, 0, 0
        while quiet < len(pairs) and moves < max_moves:
            k, m = pairs[turn % len(pairs)]
            turn += 1
            others = np.delete(idx, [k, m])
            rows = np.flatnonzero(np.minimum(np.abs(s - s[idx[k]]), np.abs(s - s[idx[m]]))
                                  <= reach)
            prof = self.pair_profile(others, rows)
            a, j = np.unravel_index(int(np.argmin(prof)), prof.shape)
            moved = np.sort(np.append(others, [rows[a], j]))
            # The same support "improved" is the profile's closed form undercutting the
            # fit by rounding (1e-11 relative): no move (it reset the cycle, up to
            # max_moves exchanges of an unchanged support).
            if not prof[a, j] < best - 1e-12 * max(best, 1.0) or np.array_equal(moved, idx):
                quiet += 1
                continue
            idx, best, moves = moved, float(prof[a, j]), moves + 1
            new_idx, best = self.exchange(idx)
            # The pair just moved is optimal given the others unless the exchange moved.
            quiet = 1 if np.array_equal(new_idx, idx) else 0
            idx = new_idx
        return idx, best


def _distinct_rows(a: np.ndarray) -> np.ndarray:
    """The distinct rows of ``a`` (B, K), first occurrences in order (np.unique with an
    axis is slow for the handful of rows here)."""
    keep = dict.fromkeys(map(tuple, a.tolist()))
    return np.array(list(keep), dtype=a.dtype).reshape(-1, a.shape[1])


def grid_fits(gs: GridSystem, cs: ConstraintSet, supports: np.ndarray) -> np.ndarray:
    """Friction- and sliding-constrained residuals (B,) mm² of grid supports (B, K)."""
    M, d = gs.M, gs.dim
    return constrained_fits(gs.H.reshape(M, d, M, d), gs.g.reshape(M, d), gs.yy,
                            gs.tangents, supports, cs.friction, cs.sliding)[0]


def grid_supports(
    search: PairSearch, cs: ConstraintSet, runs: list[Run]
) -> dict[int, GridSupport]:
    """For each allowed count K ≥ 1: the best support found on the grid.

    Starts: the two spacing-feasible combinations of the strongest runs with the lowest
    normal-force residual, and the chosen K−1 support plus its best added candidate (a
    zero added force is feasible, so the constrained residual never grows with K). The
    best start by normal-force residual is
    improved by single-force exchange and then by pair moves
    (:meth:`PairSearch.pair_exchange`); of the starts and these two improvements, the
    one with the lowest friction-constrained residual is kept. (Exchanging every start,
    as before the pair moves, left the accuracy on 60 three-force frames at 0.02 mm
    noise and 80 noise-free ones unchanged and cost ~1 ms more.)
    """
    gs = search.gs
    pool = list(dict.fromkeys(int(j) for j in nearest(gs, [r.s_mm for r in runs])))
    pool = pool[: cs.count.k_max + 2]
    run_pos: dict[int, float] = {}  # grid index -> position of the strongest run there
    for j, r in zip(nearest(gs, [r.s_mm for r in runs]), runs, strict=True):
        run_pos.setdefault(int(j), r.s_mm)
    out: dict[int, GridSupport] = {}
    prev: np.ndarray | None = None
    for K in cs.count.sizes():
        if K == 0:
            continue
        combos = [np.sort(np.array(c)) for c in itertools.combinations(pool, K)]
        combos = np.array([c for c in combos if cs.spacing.feasible_support(gs.s_mm[c])],
                          dtype=int).reshape(-1, K)
        starts = combos[np.argsort(search.fits(combos), kind="stable")[:START_PER_COUNT]]
        run_starts = np.array([[run_pos[int(j)] for j in c] for c in starts]).reshape(-1, K)
        if prev is not None:
            prof = search.add_profile(prev)
            j = int(np.argmin(prof))
            if np.isfinite(prof[j]):
                starts = np.vstack([starts, np.sort(np.append(prev, j))[None]])
        if not len(starts):
            continue
        starts = _distinct_rows(starts)
        moved, rss = search.exchange(starts[int(np.argmin(search.fits(starts)))])
        paired, _ = search.pair_exchange(moved, rss)
        cands = _distinct_rows(np.vstack([starts, moved[None], paired[None]]))
        idx = cands[int(np.argmin(grid_fits(gs, cs, cands)))]
        out[K] = GridSupport(search.refine(idx)[0], idx, run_starts)
        prev = idx
    return out


def project_spacing(cs: ConstraintSet, s: np.ndarray) -> np.ndarray | None:
    """Nearest spacing- and range-feasible positions (sorted), or None."""
    s = np.sort(cs.search_range.clip(s))
    gap = cs.spacing.min_spacing_mm
    for k in range(1, len(s)):
        s[k] = max(s[k], s[k - 1] + gap)
    for k in range(len(s) - 1, -1, -1):
        top = cs.search_range.hi_mm if k == len(s) - 1 else s[k + 1] - gap
        s[k] = min(s[k], top)
    return s if len(s) == 0 or cs.feasible_support(s) else None


def polish_starts(
    model: RodModel, lin: Linearization, cs: ConstraintSet, runs: list[Run],
    found: dict[int, GridSupport], pitch_mm: float,
) -> dict[int, tuple[np.ndarray, float, np.ndarray]]:
    """For each K in ``found``: the start of the continuous polish, as (positions (K,)
    mm, constrained residual mm² on ``lin``, constrained forces (K, d) mN).

    Candidates: the grid support refined off the grid; the same with each force that
    lies within :data:`RUN_SNAP` pitches of a relaxation run moved to the run's
    position; and the run combinations the search started from, at the runs'
    positions. Scored by the exact constrained residual of the model at those
    positions (one design for all sizes).
    """
    rpos = np.array([r.s_mm for r in runs])
    cands: dict[int, np.ndarray] = {}
    for K, sup in found.items():
        tries = [sup.s_mm, *sup.run_starts]
        if len(rpos):
            gap = np.abs(rpos[None, :] - sup.s_mm[:, None])  # (K, runs)
            j = gap.argmin(1)
            near = gap[np.arange(K), j] <= RUN_SNAP * pitch_mm
            tries.append(np.where(near, rpos[j], sup.s_mm))
        ok = [p for p in (project_spacing(cs, t) for t in tries) if p is not None]
        if ok:
            cands[K] = _distinct_rows(np.array(ok))
    if not cands:
        return {}
    union = np.unique(np.concatenate([c.ravel() for c in cands.values()]))
    U, d = len(union), model.dim
    Ar = model.project(grid_design(model, lin, union))  # = model.design, faster
    yr = model.project(model.y - model.offset(lin))
    H4 = (Ar.T @ Ar).reshape(U, d, U, d)
    g2 = (Ar.T @ yr).reshape(U, d)
    tangents = model.tangents_at(lin, union)
    out = {}
    for K, S in cands.items():
        rss, F = constrained_fits(H4, g2, float(yr @ yr), tangents,
                                  np.searchsorted(union, S), cs.friction, cs.sliding)
        b = int(np.argmin(rss))
        out[K] = (S[b], float(rss[b]), F[b])
    return out
