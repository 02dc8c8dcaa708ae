"""Method ``global``: the proven optimum over supports on the candidate grid.

Pipeline (one frame):

1. Grid and reduced Gram system on the first linearization (the smoothed measured
   shape), with the fast grid design of :mod:`rodforce.solver.model.design`.
2. For each allowed number of forces K ≤ 3, in increasing K, the exact branch and bound
   of :mod:`rodforce.solver.search.branch_bound`: the best support of K grid candidates under
   spacing, friction and sliding, with a certificate (best residual, lower bound, gap,
   supports examined and pruned). A size the count rule could not pick anyway (its
   residual would have to beat a smaller size by more than the penalty) is cut off
   early and marked ``excluded``. With ``solver="scip"`` the same problem goes to the
   mixed-integer formulation of :mod:`rodforce.solver.search.miqp` instead (an independent check).
3. The competitive sizes are polished off the grid and re-linearized
(:func:`rodforce.solver.search.polish.polish`),
   and the count is chosen on the polished residuals by :func:`choose_count` (the
   scan-corrected χ² rule shared with ``convex`` and ``paper``).
4. The chosen support's forces, covariance and intervals come from
   :func:`rodforce.solver.fit.support_fit.fit_support` on the final linearization.

Re-running the search on the re-linearized shape was tried: on 40 noisy frames it
returned the same support every time, so it is not done.

``time_limit_ms`` is honoured: the search stops at the deadline (less a reserve for the
polish and the final fit) and returns the best support so far with status
``time_limit`` and the certificate's gap (null when the deadline cut the bound pass of a
size, so no bound is known). With ``method="auto"`` a problem whose estimated work
(:func:`estimate_work_ms`) exceeds the limit, or that allows more than three forces,
goes to ``convex`` instead (:func:`auto_unsuited`, applied by the method choice of
:mod:`rodforce.solver.methods.estimate`), recorded in the warnings.

Not covered: in 3D the friction cone is handled by inner cones (feasible, not proven
optimal) and the certificate's bound relaxes friction to the sliding half-spaces.
"""

from __future__ import annotations

import math
import time

import numpy as np

from rodforce.constraints import ConstraintSet
from rodforce.errors import InputError
from rodforce.solver.fit.support_fit import fit_support
from rodforce.solver.methods.common import POLISH_BAND, lap_ms, register, result_from_fit
from rodforce.solver.model.count_rule import (
    COUNT_RULE_TEXT,
    SIGMA_FLOOR_MM,
    count_noise_variance,
    count_penalty,
    select_count,
    smooth_noise_by_count,
)
from rodforce.solver.model.design import build_grid_system
from rodforce.solver.model.grid import candidate_grid
from rodforce.solver.model.rod import RodModel
from rodforce.solver.problem import Problem, Result
from rodforce.solver.search.bounds import LocalGram
from rodforce.solver.search.branch_bound import SizeOutcome, enumerate_bounds, search_size
from rodforce.solver.search.budget import MAX_TRIPLES, SHARE, grid_within_budget, uncuttable_ms
from rodforce.solver.search.polish import polish

MAX_FORCES = 3
# Measured per-unit costs (ms) on one core, used only to predict the work.
_MS_PER_DESIGN_ENTRY = 1.5e-5  # per node x candidate x d²: design, projection, Gram
# One bulk bound pass, the open supports' tighter bounds and the exact solves, 2D;
# measured (benchmarks in the commit that set them) 3.2e-4 ms per pair at M = 191 and
# 4.5e-4 at M = 951, 2.4e-4 per triple at M = 191 (3D: 5.7e-4, under the (d/2)³ scaling).
_MS_PER_PAIR = 3.5e-4
_MS_PER_TRIPLE = 2.5e-4
_MS_FIXED = 12.0  # model, polish and final fit
# -- the method -------------------------------------------------------------------------
def _gap_cells(s_grid: np.ndarray, cs: ConstraintSet) -> int:
    """The minimum spacing in grid steps (at least 1)."""
    h = float(np.median(np.diff(s_grid))) if len(s_grid) > 1 else 1.0
    return max(int(math.ceil(cs.spacing.min_spacing_mm / h - 1e-9)), 1)


def _n_supports(M: int, K: int, gap_cells: int) -> int:
    """Number of K-subsets of M ordered cells at least ``gap_cells`` apart."""
    free = M - (K - 1) * (gap_cells - 1)
    return math.comb(free, K) if free >= K else 0


def estimate_work_ms(n_nodes: int, d: int, s_grid: np.ndarray, cs: ConstraintSet) -> float:
    """Predicted time (ms) of the exact search and its polish, from measured unit costs
    (one core): design and Gram per node·candidate·d², bounds per pair and per triple
    (∝ d³), a fixed part for the polish and the final fit."""
    M = len(s_grid)
    gap = _gap_cells(s_grid, cs)
    ks = set(cs.count.sizes())
    work = _MS_FIXED + _MS_PER_DESIGN_ENTRY * n_nodes * M * d * d
    if ks & {2, 3}:
        work += _MS_PER_PAIR * _n_supports(M, 2, gap) * (d / 2) ** 3
    if 3 in ks:
        work += _MS_PER_TRIPLE * _n_supports(M, 3, gap) * (d / 2) ** 3
    return work


def count_dof(cs: ConstraintSet, d: int) -> int:
    """Force components a fit can use freely per force: the normal ones when friction
    (or no sliding) bounds the tangential part, else all d."""
    bounded = cs.friction.mu is not None or cs.sliding.sliding == "none"
    return d - 1 if bounded else d


def choose_count(rss: dict[int, float], sigma_mm: float, model: RodModel, tau: float,
                 cs: ConstraintSet, smooth_s2=None) -> int:
    """The number of forces (:func:`rodforce.solver.model.count_rule.select_count`, shared with
    ``convex`` and ``paper``): minimize ``rss_K / σ² + τ K`` where τ is the threshold a
    residual drop must beat for noise alone to reach it with probability 1 % anywhere
    in the search range (:func:`grid_count_tau`), and σ² the larger of the model-free noise
    estimate and the largest model's residual variance, and with ``smooth_s2`` (mm², per
    count) of the noise at the columns' scale in the tested count's residual."""
    return select_count(rss, sigma_mm, model.n * model.dim, 1, count_dof(cs, model.dim),
                        tau=tau, smooth_s2=smooth_s2)


def grid_count_tau(gs, cs: ConstraintSet) -> float:
    """τ of the count rule on this grid (:func:`rodforce.solver.model.count_rule.count_penalty` with
    the Rice/Davies bound over the grid's column path).

    The scan counts all d force components, as ``convex`` and ``paper`` do, not only
    the d − 1 normal ones the search places supports with: the polished fit also uses
    the friction-bounded tangential part and re-places the forces already there. With
    d − 1 the threshold was 8.8 σ² in 2D and noise or a large bend's model error added
    a force in 2 of 40 mixed planar frames (a proximal force, and a couple of opposite
    forces on a 50° bend); with d (11.6 σ²) in none of them.
    """
    return count_penalty(gs.M, gs.dim, path_length_rad=gs.path_length(gs.dim))


def _worth_polishing(
    rss: dict[int, float], sigma_mm: float, model: RodModel, tau: float,
    cs: ConstraintSet,
) -> list[int]:
    """Sizes whose count score on the grid is within :data:`POLISH_BAND` force
    penalties of the best, and every smaller size; only those are polished and
    compete in the final count."""
    dof = count_dof(cs, model.dim)
    s2 = count_noise_variance(rss, sigma_mm, model.n * model.dim, dof)
    score = {K: v / s2 + tau * K for K, v in rss.items()}
    top = min(score.values())
    k_best = min(score, key=score.get)
    # Smaller sizes are always polished: a force between grid nodes costs its size a
    # grid residual that is not noise (on noise-free frames it made two adjacent grid
    # forces beat the one true force before polishing), and small sizes are cheap.
    return [K for K in sorted(rss) if K <= k_best or score[K] <= top + POLISH_BAND * tau]


def _search_exact(gs, cs, sizes, deadline, sigma_mm, model, tau) -> tuple[dict, bool]:
    """Exact search per size, in increasing size (up to two first: cheap, and done
    before a deadline cuts the triples). Returns the outcomes and whether a size was
    skipped.

    A size K only matters if its residual beats every smaller size k by more than
    ``(K − k − POLISH_BAND) τ σ²``: with σ² at least the model-free noise estimate, the
    count rule cannot pick it otherwise. That residual is the search's cutoff, so a
    frame with one force does not pay for proving the best triple.
    """
    s2 = max(sigma_mm, SIGMA_FLOOR_MM) ** 2  # at most the count rule's σ², so cuts stay valid

    def cutoff(K: int) -> float:
        prior = [o.rss - (K - k - POLISH_BAND) * tau * s2
                 for k, o in outcomes.items() if k < K and not o.excluded]
        return min(prior) if prior else np.inf

    local = LocalGram.build(gs.H, gs.g, gs.tangents)
    expired = (lambda: time.perf_counter() > deadline) if deadline is not None else None
    outcomes: dict[int, SizeOutcome] = {}
    for group in ([K for K in sizes if K <= 2], [K for K in sizes if K == 3]):
        if not group:
            continue
        if outcomes and expired is not None and expired():
            return outcomes, True
        bounds = enumerate_bounds(gs, cs, tuple(group), local, expired)
        for K in group:
            out = search_size(gs, K, cs, bounds[K], deadline, cutoff(K))
            if out is not None:
                outcomes[K] = out
            elif not bounds[K].en.complete:
                return outcomes, True  # cut before any support of this size was seen
    return outcomes, False


def _search_scip(gs, cs, sizes, deadline, sigma_mm, model, tau) -> tuple[dict, bool]:
    """The mixed-integer formulation (:mod:`rodforce.solver.search.miqp`), one solve per size, the
    remaining time shared between the sizes left."""
    from rodforce.solver.search.miqp import SCIP_PARAMS, solve_miqp

    outcomes: dict[int, SizeOutcome] = {}
    for i, K in enumerate(sizes):
        left = None if deadline is None else (deadline - time.perf_counter()) / (len(sizes) - i)
        if K == 0:
            outcomes[0] = SizeOutcome(0, np.zeros(0, int), gs.yy, np.zeros(0), gs.yy, 1, 1,
                                      True, True)
            continue
        if left is not None and left <= 0 and outcomes:
            return outcomes, True
        r = solve_miqp(gs, cs, K, left, scip_params=SCIP_PARAMS)
        if r is None:
            continue
        idx = (r.support[:, None] * gs.dim + np.arange(gs.dim)).ravel()
        # SCIP enumerates nodes, not supports: "supports" is unknown (-1), "examined"
        # holds SCIP's node count.
        outcomes[K] = SizeOutcome(K, r.support, r.rss, r.x[idx], min(r.lower_bound, r.rss),
                                  -1, int(r.nodes), r.status == "optimal", True,
                                  extra=r.certificate())
    return outcomes, False


def auto_unsuited(problem: Problem, model: RodModel) -> str | None:
    """Why ``method: auto`` should not take ``global`` for this frame, or None: more
    forces than the exact search handles, or more predicted work than the time limit
    (the mixed-integer path, ``solver: scip``, has its own time limit and is kept)."""
    if (problem.solver or "").lower() == "scip":
        return None
    cs = ConstraintSet.from_problem(problem, model.cl.length_mm)
    if max(cs.count.sizes()) > MAX_FORCES:
        return f"more than {MAX_FORCES} forces"
    limit = problem.time_limit_ms
    if limit is not None:
        grid = candidate_grid(cs.search_range, problem.contacts.grid_spacing_mm)
        work = estimate_work_ms(model.n, model.dim, grid, cs)
        if work > limit:
            return f"estimated {work:.0f} ms > time_limit_ms {limit:g}"
    return None


@register("global", unsuited=auto_unsuited)
def estimate_global(problem: Problem, model: RodModel) -> Result:
    t0 = time.perf_counter()
    cs = ConstraintSet.from_problem(problem, model.cl.length_mm)
    sizes = list(cs.count.sizes())
    use_scip = (problem.solver or "").lower() == "scip"
    limit = problem.time_limit_ms
    if max(sizes) > MAX_FORCES:
        raise InputError(
            "contacts.max_forces", f"method 'global' searches at most {MAX_FORCES} forces")
    grid = candidate_grid(cs.search_range, problem.contacts.grid_spacing_mm)
    work = estimate_work_ms(model.n, model.dim, grid, cs)
    budget_note = None
    if not use_scip:  # SCIP builds its own model; its time limit covers it
        def fits(g: np.ndarray) -> bool:
            gap = _gap_cells(g, cs)
            if 3 in sizes and _n_supports(len(g), 3, gap) > MAX_TRIPLES:
                return False
            return limit is None or uncuttable_ms(
                "global", model.n * model.dim, model.dim, len(g),
                _n_supports(len(g), 2, gap)) <= SHARE * limit

        grid, budget_note = grid_within_budget(
            cs.search_range, problem.contacts.grid_spacing_mm, fits,
            cs.spacing.min_spacing_mm, "to fit time_limit_ms and memory")
    # The polish and the final fit need a few ms after the search stops.
    deadline = None if limit is None else t0 + max(limit - _MS_FIXED, 0.0) / 1e3
    stage, tic = {}, time.perf_counter()
    gs = build_grid_system(model, grid)
    sigma = model.cl.noise_sigma_mm
    search = _search_scip if use_scip else _search_exact
    tau = grid_count_tau(gs, cs)
    tic = lap_ms(stage, "grid", tic)
    outcomes, skipped = search(gs, cs, sizes, deadline, sigma, model, tau)
    tic = lap_ms(stage, "search", tic)
    grid_rss = {K: o.rss for K, o in outcomes.items() if not o.excluded}
    if not grid_rss:
        raise InputError("contacts", "no support satisfies the spacing and range constraints")
    polished = {K: polish(model, grid[outcomes[K].support], cs, step_mm=_grid_step(grid))
                for K in _worth_polishing(grid_rss, sigma, model, tau, cs)}
    tic = lap_ms(stage, "polish", tic)
    # Smooth (correlated) error is measured on each polished size's own residual.
    smooth = smooth_noise_by_count(model, {K: (p.s_mm, p.lin) for K, p in polished.items()},
                                   tau)
    K_best = choose_count({K: p.rss for K, p in polished.items()}, sigma, model, tau, cs,
                          smooth)
    best = polished[K_best]
    tic = lap_ms(stage, "count", tic)
    if K_best == 0:
        result = no_force_result(model, t0)
    else:
        fit = fit_support(model, best.s_mm, cs.friction, cs.sliding, 1, best.lin,
                          intervals=False)
        result = result_from_fit(fit, model, "global", t0, cs)
        result.constraint_violation = cs.violations(fit.s_mm, fit.forces_mN, fit.tangents)
    result.backend = "scip" if use_scip else "exact-search"
    lap_ms(stage, "fit", tic)
    chosen = outcomes[K_best]
    result.certificate = {
        "objective": "residual sum of squares (mm²) on the grid, first linearization",
        "best_objective_mm2": chosen.rss,
        "lower_bound_mm2": _finite(chosen.lower_bound),
        "gap_mm2": _finite(chosen.gap),
        "supports_examined": int(sum(o.examined for o in outcomes.values())),
        "supports_pruned": int(sum(max(o.n_supports - o.examined, 0)
                                   for o in outcomes.values())),
        "time_ms": (time.perf_counter() - t0) * 1e3,
        "grid_candidates": len(grid),
        "by_count": [o.certificate() for o in outcomes.values()],
        "polished_rss_mm2": {str(k): float(p.rss) for k, p in polished.items()},
        "noise_sigma_mm": sigma,
        "smooth_noise_mm2_by_count": {str(k): float(v) for k, v in smooth.computed().items()},
        "count_rule": COUNT_RULE_TEXT,
        "count_penalty": tau,
        "estimated_work_ms": work,
        "stage_ms": stage,
    }
    if skipped or any(not o.complete for o in outcomes.values()):
        result.status = "time_limit"
        result.warnings.append("global: time limit reached; best support found so far, "
                               "see the certificate's gap")
    if not all(o.exact_solves for o in outcomes.values()):
        # an internal of the certificate, not something a user can act on
        result.certificate["notes"] = ["3D friction is solved by inner cones; the lower "
                                       "bound relaxes it to the sliding half-spaces"]
    if problem.solver and not use_scip:
        result.warnings.append(f"solver: {problem.solver!r} is not used by the exact search "
                               "(use 'scip' for the mixed-integer path)")
    if budget_note:
        result.warnings.append(budget_note)
    return result


def no_force_result(model: RodModel, t0: float) -> Result:
    """No contact: the fit is the anchor alone (``fit_support`` needs a force)."""
    lin = model.first_linearization()
    A = np.zeros((model.n * model.dim, 0))
    off = model.offset(lin)
    fitted = model.predict(A, np.zeros(0), off)
    res = np.linalg.norm(model.y.reshape(model.n, model.dim) - fitted, axis=1)
    dof = max(model.n * model.dim - model.n_anchor_params, 1)
    return Result(
        forces=[], rms_residual_mm=float(np.sqrt(np.mean(res**2))),
        max_residual_mm=float(res.max()), method="global", backend="exact-search",
        status="optimal", time_ms=(time.perf_counter() - t0) * 1e3, fitted_points_mm=fitted,
        s_nodes_mm=model.s, noise_sigma_mm=float(np.sqrt(np.sum(res**2) / dof)),
    )


def _finite(v: float) -> float | None:
    """JSON has no infinities: an unknown bound is null."""
    return float(v) if np.isfinite(v) else None


def _grid_step(grid: np.ndarray) -> float:
    return float(np.median(np.diff(grid))) if len(grid) > 1 else 1.0
