"""What every estimation method shares: the registry, the result, the count's last step.

A method is a function ``(problem, model) -> Result`` registered under its name with
:func:`register`; :func:`rodforce.solver.methods.estimate.estimate` is the only caller that
switches between methods (its fallback chain). Every method ends the same way: the
chosen support's constrained fit (:func:`rodforce.solver.fit.support_fit.fit_support`)
rendered by :func:`result_from_fit`, and the search methods choose their count with
:func:`finish`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from rodforce.constraints import ConstraintSet
from rodforce.constraints.friction import FrictionCone, SlidingDirection
from rodforce.errors import InputError
from rodforce.solver.fit.support_fit import SupportFit, fit_support
from rodforce.solver.model.count_rule import (
    COUNT_RULE_TEXT,
    SIGMA_FLOOR_MM,
    count_penalty,
    select_count,
    smooth_noise_by_count,
)
from rodforce.solver.model.design import build_grid_system
from rodforce.solver.model.grid import candidate_grid
from rodforce.solver.model.preprocess import prepare
from rodforce.solver.model.rod import RodModel
from rodforce.solver.problem import Force, Problem, Result

MethodFn = Callable[[Problem, RodModel], Result]
WhyNotFn = Callable[[Problem, RodModel], "str | None"]
METHODS: dict[str, MethodFn] = {}
"""The registered methods by name."""
AUTO_UNSUITED: dict[str, WhyNotFn] = {}
"""Per method, an optional test for ``method: auto``: the reason this frame is too big for
it (``"estimated 900 ms > time_limit_ms 500"``), or None. ``auto`` then takes the next
method for unknown positions; an explicit ``method`` is never switched."""


def register(name: str, unsuited: WhyNotFn | None = None) -> Callable[[MethodFn], MethodFn]:
    """Register a method ``(problem, model) -> Result`` under ``name`` (decorator)."""
    def deco(fn: MethodFn) -> MethodFn:
        METHODS[name] = fn
        if unsuited is not None:
            AUTO_UNSUITED[name] = unsuited
        return fn

    return deco


def build_model(problem: Problem) -> RodModel:
    """The prepared centerline and the rod model of ``problem`` (shared by all attempts)."""
    cl = prepare(problem.points_mm, problem.smoothing)
    bad = np.flatnonzero(~np.all(np.isfinite(cl.tangents), axis=1))
    if len(bad):
        # An exact fold (p[i-1] == p[i+1]) has no tangent; NaN would reach the methods.
        raise InputError(
            "centerline.points", f"the centerline folds back on itself near point {bad[0]} "
            "(counted from the tip, duplicates removed); a rod cannot turn by 180°")
    return RodModel(cl, problem.stiffness_table, problem.anchor, problem.rest_points_mm)


def friction_objects(problem: Problem) -> tuple[FrictionCone, SlidingDirection]:
    return (
        FrictionCone(problem.friction.coefficient),
        SlidingDirection(problem.friction.sliding),
    )


def normal_part(force: np.ndarray, tangent: np.ndarray) -> float:
    """2D: signed normal part along n = R(+90°) t; 3D: magnitude of the normal part (mN)."""
    if len(force) == 2:
        return float(-tangent[1] * force[0] + tangent[0] * force[1])
    return float(np.linalg.norm(force - (force @ tangent) * tangent))


def forces_from_fit(fit: SupportFit) -> list[Force]:
    ci = fit.ci95_magnitude()
    return [
        Force(
            s_mm=float(fit.s_mm[k]),
            position_mm=fit.positions_mm[k],
            force_mN=fit.forces_mN[k],
            normal_mN=normal_part(fit.forces_mN[k], fit.tangents[k]),
            tangential_mN=float(fit.forces_mN[k] @ fit.tangents[k]),
            ci95_mN=float(ci[k]),
            ci95_range_mN=(float(fit.ci95_range_mN[k, 0]), float(fit.ci95_range_mN[k, 1])),
            s_ci95_range_mm=None if fit.s_ci95_range_mm is None
            else (float(fit.s_ci95_range_mm[k, 0]), float(fit.s_ci95_range_mm[k, 1])),
        )
        for k in range(len(fit.s_mm))
    ]


def identifiability_notes(forces: list[Force]) -> list[str]:
    """A warning naming the forces whose size the data do not pin down
    (:attr:`Force.identifiable` false)."""
    loose = [f for f in forces if f.identifiable is False]
    if not loose:
        return []
    where = ", ".join(f"{f.s_mm:.1f}" for f in loose)
    return [f"forces: the data do not pin down the size of the force at s = {where} mm "
            "(its 95 % interval reaches 0 or is wider than the force, identifiable: "
            "false): read it as a force of undetermined size there"]


def result_from_fit(fit: SupportFit, model: RodModel, method: str, t0: float,
                    cs=None, shift_prior=None) -> Result:
    """Render a support fit as a :class:`Result` (time measured from ``t0``, perf_counter).

    Every method but ``known`` estimated the positions too, so its intervals profile
    them out and each position gets an interval of its own
    (:meth:`SupportFit.with_estimated_positions`, clipped to the search range of
    ``cs``, a :class:`constraints.ConstraintSet`, when given; ``shift_prior`` is what
    other frames say about the positions, see there).
    """
    if method != "known":
        search = None if cs is None else (cs.search_range.lo_mm, cs.search_range.hi_mm)
        fit = fit.with_estimated_positions(model, search, shift_prior)
    res = fit.residuals_mm
    forces = forces_from_fit(fit)
    warnings = (list(fit.warnings) + fit_quality_warnings(fit.sigma_mm, model)
                + identifiability_notes(forces))
    return Result(
        forces=forces,
        rms_residual_mm=float(np.sqrt(np.mean(res**2))),
        max_residual_mm=float(res.max()),
        method=method,
        backend=fit.backend,
        status=fit.status,
        time_ms=(time.perf_counter() - t0) * 1e3,
        iterations=fit.iterations,
        constraint_violation=dict(fit.violations),
        warnings=warnings,
        fitted_points_mm=fit.fitted_mm,
        s_nodes_mm=model.s,
        noise_sigma_mm=fit.sigma_mm,
    )


# A fit whose residual is this many times the model-free noise estimate is flagged.
POOR_FIT_RATIO = 3.0


def point_noise_mm(model: RodModel) -> float:
    """The model-free noise per coordinate seen in the points (mm), at least the
    resolution floor :data:`~rodforce.solver.model.count_rule.SIGMA_FLOOR_MM`."""
    return max(model.cl.noise_sigma_mm, SIGMA_FLOOR_MM)


def fit_quality_warnings(residual_sigma_mm: float, model: RodModel) -> list[str]:
    """A warning when the residual is far above the noise seen in the points themselves.

    The model-free estimate (4th differences) sees only the point-to-point noise; a
    residual several times larger means the shape is not one that the rod model with
    these contacts and this stiffness takes (wrong EI, unmodelled contacts, smooth
    segmentation error, a shape no rod in equilibrium takes), and the forces are
    suspect even though the solve succeeded.
    """
    noise = point_noise_mm(model)
    if residual_sigma_mm > POOR_FIT_RATIO * noise:
        return [
            f"fit: the residual per coordinate ({residual_sigma_mm:.3g} mm, "
            f"fit.noise_sigma_mm) is {residual_sigma_mm / noise:.1f} times the noise seen in "
            f"the points ({noise:.3g} mm, fit.point_noise_mm): these contacts and this "
            "stiffness do not explain the shape (an unmodelled contact, a wrong "
            "instrument.bending_stiffness_Nmm2, or smooth segmentation error); treat the "
            "forces with caution"
        ]
    return []


def check_positions(positions: np.ndarray, length_mm: float, field: str) -> None:
    """Raise :class:`InputError` on ``field`` unless every position (mm) is on the rod."""
    if np.any(positions < 0) or np.any(positions > length_mm):
        raise InputError(
            field, f"positions must lie within the instrument, 0 to {length_mm:.1f} mm "
            "from the tip")


POLISH_BAND = 0.5
"""In count penalties τ (≈ 11.6 σ² in 2D): polishing (off the grid, re-linearized) moved a
plausible model's residual by at most ~3 σ² on the benchmark frames, so a size whose
grid score trails the best by more than τ/2 cannot win and is neither polished nor,
when the search can prove it early, searched to the end (its cutoff)."""



def lap_ms(stage: dict[str, float], name: str, tic: float) -> float:
    """Record the ms since ``tic`` (a ``time.perf_counter()``) under ``name`` in a
    method's ``stage_ms``; return the new tic."""
    now = time.perf_counter()
    stage[name] = (now - tic) * 1e3
    return now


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
        Model-free noise estimate (:func:`rodforce.solver.model.preprocess.noise_sigma_mm`).
    chosen : int, optional
        The count, when the caller has chosen it already.
    count_dof, n_candidates : int, optional
        Force components per force in ``rss`` (default d) and the number of positions
        a force could take (default: the search range in 1 mm steps), for the count rule.
    tau : float, optional
        The count penalty (default: :func:`range_count_tau` on a 1 mm grid over the range).
    fits : {K: SupportFit}, optional
        Re-linearized fits the caller already has (not fitted again).
    """
    friction, sliding = friction_objects(problem)
    rss = {K: float(v[1]) for K, v in supports.items()}
    dof = model.dim if count_dof is None else count_dof
    if tau is None:
        tau = range_count_tau(model, cs, dof)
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


def range_count_tau(model: RodModel, cs: ConstraintSet, dof: int) -> float:
    """Count penalty for a method without a grid of its own: the rule's path length on
    a 1 mm grid over the search range (a force may sit anywhere in it)."""
    grid = candidate_grid(cs.search_range, 1.0)
    gs = build_grid_system(model, grid)
    return count_penalty(gs.M, dof, path_length_rad=gs.path_length(dof))


