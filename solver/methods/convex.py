"""Method ``convex``: a sparse convex relaxation on a candidate grid, then polish.

1. **Grid** (:mod:`rodforce.solver.model.grid`): candidates every ``grid_spacing_mm`` (default 1 mm)
   over the search range, one force vector each, and the reduced Gram system of
   their design ``A_all = model.design(lin, s)`` on the measured (smoothed) shape
   (computed by :func:`rodforce.solver.model.design.build_grid_system`, equal to it).
2. **Relaxation.** Each candidate force is written in its local frame and scaled by
   its influence, ``φ_j = w_j (a_j, b_j)`` (mm) with ``F_j = a_j t_j + N_j b_j``,
   ``w_j = sqrt(tr H_jj / d)``. The fit term ``‖P⊥(A F − y)‖²`` is replaced by
   ``‖R φ − c‖²`` with ``R = Λ^½ Vᵀ`` from the eigen-decomposition of the reduced
   Gram in these coordinates, truncated to eigenvalues above 1e-12 of the largest
   (the rest are flat directions no force of plausible size can excite above the
   noise; computed through a pivoted Cholesky factor,
   :func:`rodforce.solver.model.low_rank.low_rank_factor`). Backends and caching:
   :mod:`rodforce.solver.search.relaxation` (direct sparse Clarabel by default, any installed CVXPY
   solver by name through a DPP-compiled problem).
3. **Friction, convexly.** The friction set (a bowtie in 2D, the outside of a cone
   around the tangent in 3D) is not convex, so the relaxation uses its epigraph
   form: ``u_j ≥ ‖b_j‖`` (normal part) and ``|a_j| ≤ μ u_j``, and the sparsity
   penalty is ``Σ u_j``. At the optimum ``u_j = max(‖b_j‖, |a_j|/μ)``: a group
   penalty that equals the normal magnitude inside the friction set and charges
   tangential force beyond it at 1/μ per unit. It is a convex relaxation of
   "group norm + friction" in both 2D (both sides of the wire at once) and 3D; a
   known sliding direction (iv) is linear and stated exactly (``sign · a_j ≥ 0``);
   an unknown one is left to the final fit. Forces returned are always exact: the
   polish and the final :func:`rodforce.solver.fit.support_fit.fit_support` enforce friction and
   sliding on the chosen support (2D by enumerating the bowtie's sides, 3D by inner
   cones around the force's own normal direction, refined to a fixed point).
4. **Regularization rule (discrepancy principle).** In these whitened coordinates the
   noise of ``c`` is white with the per-coordinate variance σ² of the data, so the
   problem solved is ``min Σ u_j  s.t.  ‖R φ − c‖² ≤ σ̂² (r + 2 √(2 r))``: the sparsest
   (in the group sense) solution whose residual is consistent with the noise at the
   ~98th percentile of χ²_r, with σ̂ the model-free noise estimate
   (:func:`rodforce.solver.model.preprocess.noise_sigma_mm`) and r the kept rank. No per-case
   tuning.
   Solvers without second-order cones (OSQP, PIQP, ProxQP, DAQP, HiGHS) solve the
   equivalent penalized form ``‖R φ − c‖² + 2α Σ u_j`` with α found by a bracketing
   secant search on the same discrepancy (3–6 solves, so seconds rather than
   milliseconds), and a 16-sided polygon for ‖b_j‖ in 3D.
5. **Prune, cluster, search** (:mod:`rodforce.solver.search.relaxed_supports`). Active candidates
   (≥ 1e-3 of the largest) are grouped into runs; each run is a candidate contact at
   its strength-weighted mean position. For every allowed count K, spacing-feasible
   combinations of the strongest runs and the best (K−1)-support plus its best added
   candidate (so the residual cannot grow with K) are improved on the grid with normal
   forces (a free tangential part would let wrong supports fit with forces no contact
   exerts) by a cyclic exchange of single forces and then of pairs (two forces must
   move together where the relaxation merged two contacts); the candidates are
   compared by their friction-constrained residual (normal forces alone misplace
   contacts whose tangential part is large). The polish then starts from the best, by
   the model's exact constrained residual, of that support placed off the grid (a
   parabola per force), the same with its forces moved onto the relaxation's runs,
   and the run combinations at the runs' own positions.
6. **Polish, count, re-linearize.** Each size is polished continuously by a few steps
   of the paper's constrained Gauss–Newton on ``[F, s]`` (friction, spacing, range and
   a known sliding rule enforced; :func:`rodforce.solver.methods.paper.gauss_newton`), except a size
   above the best count of the starts whose score trails by more than ``global``'s
   POLISH_BAND (:func:`_can_win`: it cannot win the count). The count is chosen by
   :func:`rodforce.solver.model.count_rule.select_count` (a 1 % false-alarm test per added force,
   anywhere in the range) on these residuals, and the chosen support is
   re-linearized with exact friction and both sliding signs by
   :func:`rodforce.solver.fit.support_fit.fit_support`.

Time limit: the Clarabel solve gets the remaining time; later stages stop when the
deadline passes and the result's status is then ``"time_limit"``.
"""

from __future__ import annotations

import time

import numpy as np

from rodforce.constraints import ConstraintSet
from rodforce.solver.fit.gauss_newton import gauss_newton
from rodforce.solver.methods.common import POLISH_BAND, finish, lap_ms, register
from rodforce.solver.model.count_rule import (
    count_noise_variance,
    count_penalty,
    select_count,
    smooth_noise_by_count,
)
from rodforce.solver.model.design import build_grid_system
from rodforce.solver.model.rod import RodModel
from rodforce.solver.problem import Problem, Result
from rodforce.solver.search.budget import SHARE, grid_within_budget, uncuttable_ms
from rodforce.solver.search.relaxation import resolve_solver, solve_relaxation
from rodforce.solver.search.relaxed_supports import (
    PairSearch,
    clusters,
    grid_supports,
    polish_starts,
    project_spacing,
)

POLISH_STEPS = 8


@register("convex")
def estimate_convex(problem: Problem, model: RodModel) -> Result:
    t0 = time.perf_counter()
    cs = ConstraintSet.from_problem(problem, model.cl.length_mm)
    limit = problem.time_limit_ms
    s_cand, budget_note = grid_within_budget(
        cs.search_range, problem.contacts.grid_spacing_mm,
        lambda g: limit is None or uncuttable_ms(
            "convex", model.n * model.dim, model.dim, len(g)) <= SHARE * limit,
        cs.spacing.min_spacing_mm, "to fit time_limit_ms")
    solver, soc, direct = resolve_solver(problem.solver)
    deadline = None if problem.time_limit_ms is None else t0 + problem.time_limit_ms / 1e3
    sigma = model.cl.noise_sigma_mm
    lin = model.first_linearization()
    stage: dict[str, float] = {}
    tic = time.perf_counter()
    # Same Gram system as GridSystem.build (tested equal there), built from
    # candidate-independent integrals instead of one double integral per candidate.
    gs = build_grid_system(model, s_cand, lin)
    tic = lap_ms(stage, "grid", tic)
    remaining = None if deadline is None else max(deadline - time.perf_counter(), 1e-3)
    relax = solve_relaxation(gs, cs, sigma, solver, soc, direct, remaining)
    tic = lap_ms(stage, "relaxation", tic)
    runs = clusters(relax, s_cand)
    search = PairSearch(gs, cs.spacing.min_spacing_mm)
    found = grid_supports(search, cs, runs)
    pitch = float(np.median(np.diff(s_cand))) if len(s_cand) > 1 else 1.0
    starts = polish_starts(model, lin, cs, runs, found, pitch)
    supports: dict[int, tuple[np.ndarray, float]] = {K: (v[0], v[1]) for K, v in starts.items()}
    if cs.count.k_min == 0:
        supports[0] = (np.zeros(0), gs.yy)
    tic = lap_ms(stage, "search", tic)
    if not supports:
        # The relaxation returned no force at all (a failed or inaccurate backend): say
        # so, and let estimate's fallback chain take the frame.
        raise RuntimeError(
            f"convex: the relaxation ({relax.backend}, status {relax.status}) left no "
            "candidate support"
        )
    tau = count_penalty(gs.M, model.dim, path_length_rad=gs.path_length(model.dim))
    # Sizes are polished off the grid (a few Gauss–Newton steps on [F, s], friction and
    # sliding enforced) before the counts are compared: a large force a fraction of a
    # millimetre off leaves a residual that a spurious force would absorb.
    steps = 0
    # A known sliding rule is kept; an unknown one is left to fit_support (both signs)
    # so the polish does not commit to the sign of one first-shape fit.
    sign = {"inserting": 1, "retracting": -1, "none": 0}.get(cs.sliding.sliding)
    start_best = _best_count({K: v[1] for K, v in supports.items()}, sigma, model, tau)
    for K in sorted(starts):
        if deadline is not None and time.perf_counter() > deadline and steps:
            break
        if K > start_best and not _can_win(K, supports, sigma, model, tau):
            continue
        s0 = project_spacing(cs, starts[K][0])
        if s0 is None:
            continue
        run = gauss_newton(model, lin, s0, starts[K][2], cs, sign, POLISH_STEPS, deadline)
        steps += run.steps
        supports[K] = (run.s_mm, run.rss)
    K_best = select_count({K: v[1] for K, v in supports.items()}, sigma,
                          model.n * model.dim, gs.M, model.dim, tau=tau,
                          smooth_s2=smooth_noise_by_count(
                              model, {K: (v[0], lin) for K, v in supports.items()}, tau))
    timed_out = deadline is not None and time.perf_counter() > deadline
    tic = lap_ms(stage, "polish", tic)
    result = finish(
        problem, model, cs, supports, sigma, "convex", t0, steps, timed_out,
        extra={
            "relaxation": {
                "status": relax.status, "backend": relax.backend, "candidates": gs.M,
                "rank": relax.rank, "discrepancy_mm2": relax.rho2_mm2,
                "solve_ms": relax.solve_ms, "clusters": len(runs),
            },
        },
        chosen=K_best, count_dof=model.dim, n_candidates=gs.M, tau=tau,
    )
    lap_ms(stage, "fit", tic)
    result.certificate["stage_ms"] = stage
    result.backend = f"{relax.backend}+{result.backend}"
    if relax.status != "optimal":
        result.warnings.append(f"convex: relaxation status {relax.status!r}")
        if relax.status == "time_limit":
            result.status = "time_limit"
    if budget_note:
        result.warnings.append(budget_note)
    return result


def _scores(rss: dict[int, float], sigma_mm: float, model: RodModel,
            tau: float) -> dict[int, float]:
    """The count rule's plain scores ``rss_K / σ² + τ K`` (:func:`select_count`)."""
    s2 = count_noise_variance(rss, sigma_mm, model.n * model.dim, model.dim)
    return {K: v / s2 + tau * K for K, v in rss.items()}


def _best_count(rss: dict[int, float], sigma_mm: float, model: RodModel, tau: float) -> int:
    score = _scores(rss, sigma_mm, model, tau)
    return min(score, key=score.get)


def _can_win(K: int, supports: dict[int, tuple[np.ndarray, float]], sigma_mm: float,
             model: RodModel, tau: float) -> bool:
    """Whether size K, above the best count on the polish starts, is worth polishing:
    its start's score is within :data:`POLISH_BAND` penalties τ of the best score so far
    (smaller sizes already polished).

    Polishing only lowers a residual (Gauss–Newton accepts descent steps only), and the
    count :func:`select_count` picks is never above the plain minimizer of these scores
    (a noise estimate raised for a test only favours smaller counts), so a skipped size
    changes the count only if its polish would have dropped its score by more than the
    band. On 500 accuracy-benchmark frames (five families, noise 0–0.25 mm and corr0.1)
    the largest such drop of a size above the starts' best was 0.24 τ (99th percentile
    0.11 τ); smaller sizes are always polished (there a start can be far off: drops of
    50 τ, global's reason too). A skipped size competes with its start's residual.
    """
    score = _scores({k: v[1] for k, v in supports.items()}, sigma_mm, model, tau)
    return score[K] <= min(score.values()) + POLISH_BAND * tau
