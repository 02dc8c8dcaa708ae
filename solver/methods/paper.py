"""Method ``paper``: the seed paper's Gauss–Newton on ``x = [F, s]`` (eq. 3).

The iteration itself, with the adaptive constraint matrix C for spacing (ii),
friction (iii), the sliding sign (iv), the range and force bounds, is
:func:`rodforce.solver.fit.gauss_newton.gauss_newton`. This module is the method around it.

Sliding direction (iv): a known direction is a linear rule; an unknown one fixes the
common sign of the tangential parts from the constrained initial fit of each start
(the better of the two signs; no rule for a single force), and the final fixed-support
fit tries both signs.

Initial guesses (the paper does not give its strategy; this is ours): for every
allowed number of forces K, all spacing-feasible placements on a coarse grid over the
search range (pitch ≥ Δs_min, eight positions) plus the evenly spread placement are
scored by the residual of normal forces at those positions, and Gauss–Newton runs from
the best four; from K = 2 on, also from the best (K−1)-force solution plus one force at
the best two coarse positions. The count is chosen by
:func:`rodforce.solver.model.grid.select_count` on the converged residuals, and the winner is
re-linearized by :func:`rodforce.solver.fit.support_fit.fit_support`. ``Result.iterations`` is the
total number of Gauss–Newton steps over all starts.
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from rodforce.constraints import ConstraintSet
from rodforce.solver.fit.gauss_newton import (
    MAX_STEPS,
    GNResult,
    gauss_newton,
    initial_forces,
    normal_forces,
)
from rodforce.solver.methods.common import finish, register
from rodforce.solver.model.rod import Linearization, RodModel
from rodforce.solver.problem import Problem, Result

STARTS_PER_COUNT = 4
COARSE_POSITIONS = 8


def _coarse_starts(cs: ConstraintSet, K: int) -> list[np.ndarray]:
    rng, gap = cs.search_range, cs.spacing.min_spacing_mm
    pitch = max(gap, rng.width_mm / (COARSE_POSITIONS - 1))
    pos = np.arange(rng.lo_mm, rng.hi_mm + 1e-9, pitch)
    starts = [np.array(c) for c in itertools.combinations(pos, K)
              if cs.spacing.feasible_support(np.array(c))]
    spread = rng.lo_mm + rng.width_mm * (np.arange(K) + 0.5) / K
    if cs.spacing.feasible_support(spread):
        starts.append(spread)
    return starts


def best_gauss_newton(
    model: RodModel, lin: Linearization, cs: ConstraintSet, starts: list[np.ndarray],
    deadline: float | None = None, forces: list[np.ndarray | None] | None = None,
    max_steps: int = MAX_STEPS,
) -> tuple[GNResult | None, int]:
    """Gauss–Newton from each start (K,) mm; the best run and the total number of steps.

    ``forces[i]`` (K, d) is the initial force of start i, or None for the constrained
    least-squares forces at the start positions.
    """
    best, total = None, 0
    for i, s0 in enumerate(starts):
        if deadline is not None and time.perf_counter() > deadline and best is not None:
            break
        s0 = np.asarray(s0, float)
        F0 = None if forces is None else np.array(forces[i], dtype=float)
        if F0 is not None and np.any(np.linalg.norm(F0, axis=1) == 0):
            # A new force without a guess: its normal least-squares part picks its side.
            zero = np.linalg.norm(F0, axis=1) == 0
            F0[zero] = normal_forces(model, lin, s0)[zero]
        if F0 is None:
            init = initial_forces(model, lin, s0, cs)
            if init is None:
                continue
            F0, sign = init
        else:
            ft = np.einsum("kd,kd->k", F0, model.tangents_at(lin, s0))
            sign = {"inserting": 1, "retracting": -1, "none": 0}.get(
                cs.sliding.sliding, 1 if ft.sum() >= 0 else -1)
        run = gauss_newton(model, lin, s0, F0, cs, sign, max_steps, deadline)
        total += run.steps
        if best is None or run.rss < best.rss:
            best = run
    return best, total


def screen_starts(
    model: RodModel, lin: Linearization, starts: list[np.ndarray], keep: int
) -> list[np.ndarray]:
    """The ``keep`` starts (K,) mm whose normal forces fit best at fixed positions."""
    yr = model.project(model.y - model.offset(lin))
    scores = []
    for s0 in starts:
        A = model.project(model.design(lin, s0))
        r = yr - A @ normal_forces(model, lin, s0).ravel()
        scores.append(float(r @ r))
    order = np.argsort(scores)[:keep]
    return [starts[i] for i in order]


def _extend(cs: ConstraintSet, prev: np.ndarray, coarse: np.ndarray) -> list[np.ndarray]:
    """The previous count's solution plus one force at each feasible coarse position."""
    out = []
    for p in coarse:
        s = np.sort(np.append(prev, p))
        if cs.spacing.feasible_support(s):
            out.append(s)
    return out


@register("paper")
def estimate_paper(problem: Problem, model: RodModel) -> Result:
    t0 = time.perf_counter()
    cs = ConstraintSet.from_problem(problem, model.cl.length_mm)
    deadline = None if problem.time_limit_ms is None else t0 + problem.time_limit_ms / 1e3
    lin = model.first_linearization()
    sigma = model.cl.noise_sigma_mm
    sizes = [K for K in cs.count.sizes() if K > 0]
    coarse = {K: _coarse_starts(cs, K) for K in sizes}
    grid_s = np.unique(np.concatenate([np.ravel(c) for K in sizes for c in coarse[K]]
                                      or [np.zeros(0)]))
    yr = model.project(model.y - model.offset(lin))
    supports: dict[int, tuple[np.ndarray, float]] = {}
    if cs.count.k_min == 0:
        supports[0] = (np.zeros(0), float(yr @ yr))
    steps, timed_out, prev = 0, False, None
    for K in sizes:
        if deadline is not None and time.perf_counter() > deadline and supports:
            timed_out = True
            break
        starts = screen_starts(model, lin, coarse[K], STARTS_PER_COUNT)
        if prev is not None:  # nested: the best K-1 solution plus one more force
            starts += screen_starts(model, lin, _extend(cs, prev, grid_s),
                                    STARTS_PER_COUNT // 2)
        best, n_steps = best_gauss_newton(model, lin, cs, starts, deadline)
        steps += n_steps
        if best is not None:
            supports[K] = (best.s_mm, best.rss)
            prev = best.s_mm
    return finish(problem, model, cs, supports, sigma, "paper", t0, steps, timed_out,
                  extra={"starts_per_count": STARTS_PER_COUNT})


__all__ = ["GNResult", "best_gauss_newton", "finish", "gauss_newton", "initial_forces"]
