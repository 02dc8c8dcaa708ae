"""Method ``paper``: the seed paper's Gauss–Newton on ``x = [F, s]`` (eq. 3).

The iteration itself, with the adaptive constraint matrix C for spacing (ii),
friction (iii), the sliding sign (iv), the range and force bounds, is
:func:`solver.gauss_newton.gauss_newton`. This module is the method around it.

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
:func:`solver.grid.select_count` on the converged residuals, and the winner is
re-linearized by :func:`solver.support_fit.fit_support`. ``Result.iterations`` is the
total number of Gauss–Newton steps over all starts.
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from constraints import ConstraintSet
from solver.count_rule import (
    COUNT_RULE_TEXT,
    count_penalty,
    select_count,
    smooth_noise_by_count,
)
from solver.estimate import friction_objects, register, result_from_fit
from solver.gauss_newton import MAX_STEPS, GNResult, gauss_newton, initial_forces, normal_forces
from solver.grid import candidate_grid
from solver.grid_design import build_grid_system
from solver.model import Linearization, RodModel
from solver.problem import Problem, Result
from solver.support_fit import SupportFit, fit_support

STARTS_PER_COUNT = 4
COARSE_POSITIONS = 8


def finish(
    problem: Problem,
    model: RodModel,
    cs: ConstraintSet,
    supports: dict[int, tuple[np.ndarray, float]],
    sigma_mm: float,
    method: str,
    t0: float,
    steps: int,
    timed_out: bool,
    extra: dict | None = None,
    chosen: int | None = None,
    count_dof: int | None = None,
    n_candidates: int | None = None,
    fits: dict[int, SupportFit] | None = None,
    tau: float | None = None,
) -> Result:
    """Choose the count, re-linearize the chosen support, render the result.

    Parameters
    ----------
    supports : {K: ((K,) mm, rss mm²)}
        The best support found for each number of forces K and its residual on the
        first linearization (all counts compared on the same shape).
    sigma_mm : float
        Model-free noise estimate (:func:`solver.preprocess.noise_sigma_mm`).
    chosen : int, optional
        The count, when the caller has chosen it already.
    count_dof, n_candidates : int, optional
        Force components per force in ``rss`` (default d) and the number of positions
        a force could take (default: the search range in 1 mm steps), for the count rule.
    tau : float, optional
        The count penalty (default: :func:`count_tau` on a 1 mm grid over the range).
    fits : {K: SupportFit}, optional
        Re-linearized fits the caller already has (not fitted again).
    """
    friction, sliding = friction_objects(problem)
    rss = {K: float(v[1]) for K, v in supports.items()}
    dof = model.dim if count_dof is None else count_dof
    if tau is None:
        tau = count_tau(model, cs, dof)
    smooth = None
    if chosen is None:
        # The residuals of all counts are on the first linearization (see ``supports``).
        lin = model.first_linearization()
        smooth = smooth_noise_by_count(model, {K: (v[0], lin) for K, v in supports.items()},
                                       tau)
        chosen = select_count(rss, sigma_mm, model.n * model.dim, 1, dof, tau=tau,
                              smooth_s2=smooth)
    order = sorted(rss, key=lambda k: k != chosen)
    if chosen == 0:
        return _no_force_result(model, cs, rss, sigma_mm, method, t0, steps, extra)
    fit: SupportFit | None = None
    for K in order:  # the chosen count first; the others only if its fit fails
        if fits and K in fits:
            fit = fits[K]
            break
        try:
            fit = fit_support(model, np.sort(supports[K][0]), friction, sliding,
                              problem.relinearize_iterations, intervals=False)
            break
        except RuntimeError:
            continue
    if fit is None:
        raise RuntimeError(f"{method}: no feasible support")
    result = result_from_fit(fit, model, method, t0, cs)
    result.iterations = int(steps)
    result.constraint_violation = cs.violations(fit.s_mm, fit.forces_mN, fit.tangents)
    if timed_out:
        result.status = "time_limit"
        result.warnings.append(f"{method}: time limit reached; best support found so far")
    result.certificate = {
        "rss_by_count_mm2": {str(k): v for k, v in rss.items()},
        "noise_sigma_mm": float(sigma_mm),
        "count_rule": COUNT_RULE_TEXT,
        "count_penalty": float(tau),
        **({"smooth_noise_mm2_by_count": {str(k): float(v) for k, v in smooth.computed().items()}}
           if smooth is not None else {}),
        **(extra or {}),
    }
    return result


def _no_force_result(model, cs, rss, sigma_mm, method, t0, steps, extra) -> Result:
    """The answer "no contact": the anchor alone explains the shape within the noise."""
    lin = model.first_linearization()
    A0 = np.zeros((model.n * model.dim, 0))
    fitted = model.predict(A0, np.zeros(0), model.offset(lin))
    res = np.linalg.norm(model.y.reshape(model.n, model.dim) - fitted, axis=1)
    return Result(
        forces=[], rms_residual_mm=float(np.sqrt(np.mean(res**2))),
        max_residual_mm=float(res.max()), method=method, backend="none", status="optimal",
        time_ms=(time.perf_counter() - t0) * 1e3, iterations=int(steps),
        constraint_violation=cs.violations(np.zeros(0), np.zeros((0, model.dim)),
                                           np.zeros((0, model.dim))),
        certificate={"rss_by_count_mm2": {str(k): v for k, v in rss.items()},
                     "noise_sigma_mm": float(sigma_mm), **(extra or {})},
        fitted_points_mm=fitted, s_nodes_mm=model.s, noise_sigma_mm=float(sigma_mm),
    )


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


def count_tau(model: RodModel, cs: ConstraintSet, dof: int) -> float:
    """Count penalty for a method without a grid of its own: the rule's path length on
    a 1 mm grid over the search range (a force may sit anywhere in it)."""
    grid = candidate_grid(cs.search_range, 1.0)
    gs = build_grid_system(model, grid)
    return count_penalty(gs.M, dof, path_length_rad=gs.path_length(dof))


__all__ = ["GNResult", "best_gauss_newton", "finish", "gauss_newton", "initial_forces"]
