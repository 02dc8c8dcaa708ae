"""Branch and bound over the supports of one size on a candidate grid (method ``global``).

For K forces (≤ 3) the search finds the support — K grid candidates at least
``Δs_min`` apart — whose constrained residual (friction, sliding) is smallest, and
proves it:

1. Every feasible support gets a lower bound (the unconstrained residual on a
   Lagrangian Gram, valid by weak duality), all supports at once
   (:mod:`rodforce.solver.search.bounds`).
2. The supports with the lowest bounds get an upper bound (the exact residual with
   purely normal forces, which satisfy every friction and sliding rule); the best of
   them seed the incumbent: those supports are solved exactly
   (:func:`rodforce.solver.fit.batch_qp.constrained_batch`).
3. Supports whose lower bound beats the incumbent get tighter bounds of their own (the
   Lagrangian with other multipliers, then :func:`rodforce.solver.search.bounds.dual_bounds`);
   those still below are solved exactly in increasing order of their bound, until the
   next bound reaches the incumbent: every support left has a bound ≥ incumbent, so none
   can beat it.

Bounds of one size say nothing about another (adding a force can only lower the
residual), so each size is searched on its own bounds. A support is pruned only when
its bound exceeds the incumbent by more than 1e-8 of the residual scale (the rounding
of the Schur complements, checked in exact arithmetic, is far below that).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from rodforce.constraints import ConstraintSet
from rodforce.solver.fit.batch_qp import BatchSolution, constrained_batch
from rodforce.solver.model.grid import GridSystem
from rodforce.solver.search.bounds import (
    BoundSystem,
    Enumeration,
    LocalGram,
    bound_system,
    dual_bounds,
    enumerate_unconstrained,
    support_values,
)

STAGE1_RHOS = (3e-6, 1e-4, 1e-8)
"""Relative Lagrange multipliers of the Lagrangian bound (see exact_supports.bound_system):
the first for every support at once, the others for the supports it leaves open."""
SEED_POOL = 256
"""Supports with the lowest lower bounds whose normal-forces-only residual is computed to
pick the seeds of the incumbent."""
PER_FORCE_MIN = 256
"""Open supports from which per-force multipliers are worth their Newton steps."""
PROBE_FROM = 1024
"""Open supports after the refined bounds from which the :data:`PROBE` lowest are solved
before the dual bounds."""
PROBE = 32
"""Supports solved exactly first, the lowest refined lower bounds (:data:`PROBE_FROM`)."""
DUAL_PROBE = 4096
"""Open supports the common-multiplier bound is tried on before the rest."""
COMMON_KEPT_MAX = 0.5
"""Share of the probe the common-multiplier bound may leave open before the remaining
supports skip it for the per-force bound (which contains it)."""


@dataclass
class SizeBounds:
    """What :func:`search_size` starts from for one size.

    ``en``: every support's bulk lower bound; ``ub``: every support's achieved upper
    bound, or None; then ``refine``: further bound systems, applied to the supports the
    bulk bound leaves open, and ``seeder``: the normal-forces-only system whose residuals
    (achieved values) rank the seeds when ``ub`` is None.
    """

    en: Enumeration
    ub: np.ndarray | None
    refine: tuple[BoundSystem, ...] = ()
    seeder: BoundSystem | None = None


@dataclass
class SizeOutcome:
    """Exact search over the supports of one size K on the grid."""

    K: int
    support: np.ndarray  # (K,) candidate indices
    rss: float  # incumbent (mm²)
    x: np.ndarray  # (K*d,) mN
    lower_bound: float  # mm²
    n_supports: int
    examined: int
    complete: bool
    exact_solves: bool  # False: some support solve was not proven optimal (3D friction)
    extra: dict | None = None  # backend details (SCIP: status, nodes, big-M)
    excluded: bool = False  # no support of this size beats the count rule's cutoff

    @property
    def gap(self) -> float:
        return max(self.rss - self.lower_bound, 0.0)

    def certificate(self) -> dict:
        """JSON-ready; an unknown bound (the deadline cut the bound pass) is null."""
        def num(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        return {
            "forces": self.K,
            "best_rss_mm2": float(self.rss),
            "lower_bound_mm2": num(self.lower_bound),
            "gap_mm2": num(self.gap),
            "relative_gap": num(self.gap / max(abs(self.rss), 1e-300)),
            "supports": int(self.n_supports) if self.n_supports >= 0 else None,
            "examined": int(self.examined),
            "pruned": int(self.n_supports - self.examined) if self.n_supports >= 0 else None,
            "complete": bool(self.complete),
            "support_solves_exact": bool(self.exact_solves),
            "excluded_by_count_rule": bool(self.excluded),
            **(self.extra or {}),
        }


@dataclass
class _Batch:
    """Gather sub-Grams of a batch of supports from the grid system."""

    gs: GridSystem

    def gather(self, supports: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sub-Grams (B, K*d, K*d), sub-vectors (B, K*d), tangents (B, K, d)."""
        d = self.gs.dim
        cols = (supports[:, :, None] * d + np.arange(d)).reshape(len(supports), -1)
        return (self.gs.H[cols[:, :, None], cols[:, None, :]], self.gs.g[cols],
                self.gs.tangents[supports])

    def solve(self, supports: np.ndarray, cs: ConstraintSet, below: float = np.inf,
              margin: float = 0.0) -> BatchSolution:
        """Constrained solves; supports that cannot get ``margin`` below ``below`` (mm²)
        may be left unsolved (value +inf, see ``constrained_batch``'s ``cutoff``)."""
        yy = self.gs.yy
        return constrained_batch(*self.gather(supports), cs.friction, cs.sliding,
                                 cutoff=0.5 * (below - yy), slack=0.5 * margin)


def enumerate_bounds(
    gs: GridSystem, cs: ConstraintSet, sizes: tuple[int, ...], local: LocalGram,
    expired=None,
) -> dict[int, SizeBounds]:
    """For each size: every support's lower bound (an :class:`Enumeration`) and what
    tightens it and seeds the search (:class:`SizeBounds`).

    Normal parts only (F_t = 0) satisfy friction and every sliding rule, so those
    residuals are achieved values; with F_t = 0 imposed (sliding "none", μ = 0) they
    are exact and serve as the bound too. Otherwise the bound is a Lagrangian one, with
    the first multiplier of :data:`STAGE1_RHOS` for all supports at once; the others
    (the best multiplier differs between frames) are applied by :func:`search_size` to
    the few supports the first leaves open, and the normal-forces-only residuals are
    computed only for the seeds' candidates: on a 3D frame's 862 752 triples a bulk pass
    costs 160 ms (normal only) and 380 ms (Lagrangian), and after the first pass a few
    hundred supports remain open.
    """
    mu = cs.friction.mu
    no_tan = cs.sliding.sliding == "none" or mu == 0
    spacing = cs.spacing.min_spacing_mm
    nb = bound_system(local, mu, True)
    if no_tan:
        upper = enumerate_unconstrained(nb.H, nb.g, gs.yy, gs.s_mm, nb.d_eff, sizes, spacing,
                                        expired)
        return {K: SizeBounds(e, e.rss) for K, e in upper.items()}
    rhos = STAGE1_RHOS if mu else STAGE1_RHOS[:1]
    bs = bound_system(local, mu, False, rhos[0])
    refine = tuple(bound_system(local, mu, False, rho) for rho in rhos[1:])
    lower = enumerate_unconstrained(bs.H, bs.g, gs.yy, gs.s_mm, bs.d_eff, sizes, spacing,
                                    expired)
    return {K: SizeBounds(e, None, refine, nb) for K, e in lower.items()}


def search_size(
    gs: GridSystem, K: int, cs: ConstraintSet, bounds: tuple[Enumeration, np.ndarray],
    deadline: float | None = None, cutoff: float = np.inf,
) -> SizeOutcome | None:
    """Best constrained support of K forces on ``gs`` with its certificate, from the
    bounds of :func:`enumerate_bounds`; None when no support of this size is feasible.

    ``cutoff`` (mm²): supports whose residual is not below it do not matter to the
    caller (the count rule would not pick them), so they are pruned as if the incumbent
    were that good. If no support beats it, the outcome is marked ``excluded``: its
    lower bound is then the cutoff, i.e. "no support of this size can be chosen".
    """
    expired = (lambda: time.perf_counter() > deadline) if deadline is not None else None
    if K == 0:
        return SizeOutcome(0, np.zeros(0, int), gs.yy, np.zeros(0), gs.yy, 1, 1, True, True)
    mu = cs.friction.mu
    no_tan = cs.sliding.sliding == "none" or mu == 0
    en = bounds.en
    N = len(en.rss)
    if N == 0:
        return None
    # Rounding in the Schur complements stays far below 1e-8 yy (checked in exact
    # arithmetic); a support is pruned only when its bound beats the incumbent by more.
    margin = 1e-8 * max(gs.yy, 1e-300)
    solver = _Batch(gs)
    best = _Incumbent()
    lb = en.rss.copy()
    seed = _seeds(gs, en, lb, bounds)
    best.update(seed, solver.solve(en.supports[seed], cs, np.inf, margin), gs.yy)

    def threshold() -> float:
        return min(best.rss, cutoff) + margin

    open_ = lb < threshold()
    open_[seed] = False
    pool = np.flatnonzero(open_)
    complete, examined = en.complete, len(seed)

    def tighten(pool: np.ndarray, bound_of) -> np.ndarray:
        """Raise the bounds of ``pool`` with ``bound_of(idx)`` in batches; the ones still
        below the incumbent."""
        nonlocal complete
        for c0 in range(0, len(pool), 4096):
            if expired is not None and expired():
                complete = False
                break
            idx = pool[c0 : c0 + 4096]
            lb[idx] = np.maximum(lb[idx], bound_of(idx))
        return pool[lb[pool] < threshold()]

    def dual(idx: np.ndarray, per_force: bool = False) -> np.ndarray:
        Hs, g_s, tg = solver.gather(en.supports[idx])
        return gs.yy + 2.0 * dual_bounds(Hs, g_s, tg, mu, cs.sliding, per_force=per_force)

    for bs in bounds.refine:  # the other Lagrange multipliers, on the open supports
        pool = tighten(pool, lambda idx, bs=bs: support_values(bs, gs.yy, en.supports[idx]))
    if complete and len(pool) > PROBE_FROM:
        # The refined bounds rank the supports far better than the bulk one (a 2D
        # known-anchor triple's optimum: 8th of 32 649 open, against 14 771st): solving
        # the lowest first gives an incumbent that leaves the dual bounds below a few
        # hundred supports instead of tens of thousands (~10-20 µs each).
        probe = pool[np.argpartition(lb[pool], PROBE - 1)[:PROBE]]
        best.update(probe, solver.solve(en.supports[probe], cs, best.rss, margin), gs.yy)
        examined += len(probe)
        pool = np.setdiff1d(pool, probe, assume_unique=True)
        pool = pool[lb[pool] < threshold()]
    if complete and mu and not no_tan and len(pool):
        # Per support: the best common Lagrange multiplier on a grid, then, where many
        # stay open, one per force (a known anchor leaves most open under a common one:
        # 110 000 exact solves → 22 on a 2D frame; for a few, solving them exactly is
        # cheaper than the Newton steps, ~5 ms a batch). The per-force bound starts from
        # the best common multiplier, so it is never lower: where the common one alone
        # prunes little of a first batch (a known anchor's triples in 3D under a loose
        # incumbent: 2 % of 44 000, 0.8 s of a 3 s frame), the rest go to the per-force
        # bound at once.
        head, rest = pool[:DUAL_PROBE], pool[DUAL_PROBE:]
        head = tighten(head, dual)
        if complete and len(head) <= COMMON_KEPT_MAX * DUAL_PROBE:
            rest = tighten(rest, dual)
        # The rest stays open even when the deadline cut the head short: the bound the
        # search reports then covers it.
        pool = np.concatenate([head, rest])
        if complete and len(pool) > PER_FORCE_MIN:
            pool = tighten(pool, lambda idx: dual(idx, per_force=True))
    pool = pool[np.argsort(lb[pool], kind="stable")]
    pos, batch = 0, 16
    while complete and pos < len(pool) and lb[pool[pos]] < threshold():
        if expired is not None and expired():
            complete = False
            break
        idx = pool[pos : pos + batch]
        idx = idx[lb[idx] < threshold()]
        # Pruned on the incumbent only, not on ``cutoff``: an excluded size still
        # reports its best support.
        best.update(idx, solver.solve(en.supports[idx], cs, best.rss, margin), gs.yy)
        examined += len(idx)
        pos += batch
        batch = min(2 * batch, 256)
    if best.index < 0:
        return None
    bound = min(best.rss if best.exact else min(best.rss, best.lower), cutoff)
    if not complete:
        rest = pool[pos:]
        if len(rest):
            bound = min(bound, float(np.min(lb[rest])) - margin)
        bound = min(bound, en.rest_bound)
    return SizeOutcome(K, en.supports[best.index], best.rss, best.x, bound, N, examined,
                       complete, best.exact, excluded=best.rss >= cutoff)


def _seeds(gs: GridSystem, en: Enumeration, lb: np.ndarray, bounds: SizeBounds
           ) -> np.ndarray:
    """Up to 16 supports to solve first: the best achieved upper bounds, among all
    supports (``bounds.ub``) or among the :data:`SEED_POOL` lowest lower bounds."""
    # −inf marks a value too ill-conditioned to trust: no information.
    fin = np.flatnonzero(np.isfinite(lb))
    if bounds.ub is not None and np.any(np.isfinite(bounds.ub)):
        fin, key = np.flatnonzero(np.isfinite(bounds.ub)), bounds.ub
    elif bounds.seeder is not None and len(fin):
        if len(fin) > SEED_POOL:
            fin = fin[np.argpartition(lb[fin], SEED_POOL - 1)[:SEED_POOL]]
        vals = support_values(bounds.seeder, gs.yy, en.supports[fin])
        key = np.full(len(lb), np.inf)
        key[fin] = np.where(np.isfinite(vals), vals, np.inf)
    else:
        key = lb
    seed = fin if len(fin) <= 16 else fin[np.argpartition(key[fin], 15)[:16]]
    return seed if len(seed) else np.arange(min(len(lb), 16))


@dataclass
class _Incumbent:
    rss: float = np.inf
    index: int = -1
    x: np.ndarray = field(default=None)  # type: ignore[assignment]
    lower: float = np.inf  # smallest lower bound among examined supports
    exact: bool = True

    def update(self, idx: np.ndarray, sol: BatchSolution, yy: float) -> None:
        if len(idx) == 0:
            return
        rss = yy + 2.0 * sol.value
        self.lower = min(self.lower, float(np.min(yy + 2.0 * sol.lower)))
        self.exact &= bool(np.all(sol.exact))
        j = int(np.argmin(rss))
        if rss[j] < self.rss:
            self.rss, self.index, self.x = float(rss[j]), int(idx[j]), sol.x[j]
