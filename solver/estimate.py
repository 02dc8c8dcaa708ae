"""One entry point for every estimation method: :func:`estimate`.

Methods register a function ``(problem, model) -> Result`` in :data:`METHODS`;
``known`` lives here because it is the building block of the others.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from constraints.friction import FrictionCone, SlidingDirection
from solver.model import RodModel
from solver.preprocess import prepare
from solver.problem import Force, Problem, Result
from solver.support_fit import SupportFit, fit_support

MethodFn = Callable[[Problem, RodModel], Result]
METHODS: dict[str, MethodFn] = {}


def register(name: str) -> Callable[[MethodFn], MethodFn]:
    def deco(fn: MethodFn) -> MethodFn:
        METHODS[name] = fn
        return fn

    return deco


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


def result_from_fit(fit: SupportFit, model: RodModel, method: str, t0: float,
                    cs=None) -> Result:
    """Render a support fit as a :class:`Result` (time measured from ``t0``, perf_counter).

    Every method but ``known`` estimated the positions too, so its intervals profile
    them out and each position gets an interval of its own
    (:meth:`SupportFit.with_estimated_positions`, clipped to the search range of
    ``cs``, a :class:`constraints.ConstraintSet`, when given).
    """
    if method != "known":
        search = None if cs is None else (cs.search_range.lo_mm, cs.search_range.hi_mm)
        fit = fit.with_estimated_positions(model, search)
    res = fit.residuals_mm
    warnings = list(fit.warnings) + fit_quality_warnings(fit.sigma_mm, model)
    return Result(
        forces=forces_from_fit(fit),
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


def fit_quality_warnings(residual_sigma_mm: float, model: RodModel) -> list[str]:
    """A warning when the residual is far above the noise seen in the points themselves.

    The model-free estimate (4th differences) sees only the point-to-point noise; a
    residual several times larger means the shape is not one that the rod model with
    these contacts and this stiffness takes (wrong EI, unmodelled contacts, smooth
    segmentation error, a shape no rod in equilibrium takes), and the forces are
    suspect even though the solve succeeded.
    """
    from solver.grid import SIGMA_FLOOR_MM

    noise = max(model.cl.noise_sigma_mm, SIGMA_FLOOR_MM)
    if residual_sigma_mm > POOR_FIT_RATIO * noise:
        return [
            f"fit: the residual ({residual_sigma_mm:.3g} mm per coordinate) is "
            f"{residual_sigma_mm / noise:.1f}x the noise seen in the points ({noise:.3g} mm): "
            "the shape is not explained by these contacts and this stiffness; treat the "
            "forces with caution"
        ]
    return []


def check_positions(positions: np.ndarray, length_mm: float, field: str) -> None:
    if np.any(positions < 0) or np.any(positions > length_mm):
        raise ValueError(
            f"{field}: positions must lie within the instrument, 0 to {length_mm:.1f} mm "
            "from the tip"
        )


@register("known")
def estimate_known(problem: Problem, model: RodModel) -> Result:
    t0 = time.perf_counter()
    pos = np.asarray(problem.contacts.known_positions_mm or (), dtype=float)
    if len(pos) == 0:
        raise ValueError("contacts.known_positions_mm: method 'known' needs at least one position")
    check_positions(pos, model.cl.length_mm, "contacts.known_positions_mm")
    order = np.argsort(pos)
    if np.any(np.diff(pos[order]) <= 0):
        raise ValueError("contacts.known_positions_mm: positions must be distinct")
    friction, sliding = friction_objects(problem)
    fit = fit_support(model, pos[order], friction, sliding, problem.relinearize_iterations)
    return result_from_fit(fit, model, "known", t0)


def resolve_method(problem: Problem) -> str:
    if problem.method != "auto":
        return problem.method
    if problem.contacts.known_positions_mm:
        return "known"
    for name in ("global", "convex", "paper"):
        if name in METHODS:
            return name
    raise ValueError("method: no method for unknown contact positions is available")


def lap_ms(stage: dict[str, float], name: str, tic: float) -> float:
    """Record the ms since ``tic`` (a ``time.perf_counter()``) under ``name`` in a
    method's ``stage_ms``; return the new tic."""
    now = time.perf_counter()
    stage[name] = (now - tic) * 1e3
    return now


def build_model(problem: Problem) -> RodModel:
    cl = prepare(problem.points_mm, problem.smoothing)
    bad = np.flatnonzero(~np.all(np.isfinite(cl.tangents), axis=1))
    if len(bad):
        # An exact fold (p[i-1] == p[i+1]) has no tangent: refuse it by name rather than
        # let NaN reach the methods (found by the property tests, where it ended in an
        # IndexError deep inside a method).
        raise ValueError(
            f"centerline.points: the centerline folds back on itself near point {bad[0]} "
            "(counted from the tip, duplicates removed); a rod cannot turn by 180°")
    return RodModel(cl, problem.stiffness_table, problem.anchor, problem.rest_points_mm)


def estimate(problem: Problem) -> Result:
    """Estimate the contact forces of one frame.

    Raises
    ------
    ValueError
        With a message that starts with the offending field, for bad input.
    """
    load_methods()  # first call only: imports are not the frame's time
    t0 = time.perf_counter()
    method = resolve_method(problem)
    if method not in METHODS:
        why = "; ".join(f"{m}: {e}" for m, e in LOAD_ERRORS.items())
        raise ValueError(f"method: {method!r} is not available" + (f" ({why})" if why else ""))
    model = build_model(problem)
    result = solve_with_fallback(problem, model, method)
    result.time_ms = (time.perf_counter() - t0) * 1e3
    return result


# -- fallback chain ----------------------------------------------------------------------
FAILED_STATUSES = frozenset({"failed", "inaccurate", "optimal_inaccurate", "infeasible",
                             "infeasible_inaccurate", "unbounded", "error", "solver_error"})
FALLBACK_SHARE = 0.25
"""A fallback gets the time left of the request's limit, but at least this share of it,
so a frame whose method failed may take up to (1 + 0.25 k) × time_limit_ms for k
fallbacks (at most two)."""


def fallback_chain(method: str, solver: str | None) -> list[tuple[str, str | None]]:
    """The attempts, in order, as ``(method, solver)``; the first is the request's own.

    - ``global``: with ``solver="scip"`` the exact search next; then ``convex``.
    - ``paper``: then ``convex``.
    - ``convex``: the other relaxation backend (direct Clarabel <-> CVXPY's ECOS).
    - ``known``: none (its tiny QPs already retry DAQP -> Clarabel); and ``known`` is
      never a fallback, since it would need the positions the other methods search.
    """
    chain = [(method, solver)]
    scip = (solver or "").lower() == "scip"
    if method == "global" and scip:
        chain.append(("global", None))
    if method in ("global", "paper"):
        chain.append(("convex", None))
    elif method == "convex":
        direct = solver is None or str(solver).strip().lower() == "clarabel"
        chain.append(("convex", "ecos" if direct else None))
    return [(m, s) for m, s in chain if m in METHODS]


def failure_of(result: Result) -> str | None:
    """Why a method's result cannot be returned as it is, or None if it can.

    A bad status of the result or of the convex relaxation's backend, or a non-finite
    number. ``time_limit`` is not a failure: the best answer so far is returned, flagged.
    """
    if result.status in FAILED_STATUSES:
        return f"status {result.status!r}"
    relax = (result.certificate or {}).get("relaxation") or {}
    if relax.get("status") in FAILED_STATUSES:
        return f"backend {relax.get('backend')!r} status {relax['status']!r}"
    numbers = [result.rms_residual_mm, result.max_residual_mm]
    for f in result.forces:
        numbers += [f.s_mm, f.normal_mN, f.tangential_mN, f.ci95_mN, *f.force_mN,
                    *f.position_mm, *(f.ci95_range_mN or ()),
                    *(f.s_ci95_range_mm or ())]
    if not np.all(np.isfinite(np.asarray(numbers, dtype=float))):
        return "non-finite values in the solution"
    return None


def solve_with_fallback(problem: Problem, model: RodModel, method: str) -> Result:
    """Run ``method``; if it fails, the next attempt of :func:`fallback_chain`.

    A failure is an exception that is not a bad-input ``ValueError``
    (:func:`names_a_field`; a ``LinAlgError`` is a failure), or a result that
    :func:`failure_of` rejects.
    The result returned is the first that does not fail: its ``method`` and ``backend``
    say what produced it, ``warnings`` say what failed before, and
    ``certificate["fallback"]`` lists the failed attempts. If every attempt fails, a
    ``RuntimeError`` naming every failure is raised, except that an exception other
    than ``ValueError`` from the request's own method (a bug) is raised again, with the
    fallbacks noted. Forces of a failed solve are never returned.
    """
    t0 = time.perf_counter()
    limit = problem.time_limit_ms
    failed: list[dict] = []
    first_exc: BaseException | None = None
    for i, (name, solver) in enumerate(fallback_chain(method, problem.solver)):
        attempt = problem
        if i > 0:
            left = None if limit is None else max(
                limit - (time.perf_counter() - t0) * 1e3, FALLBACK_SHARE * limit)
            attempt = replace(problem, method=name, solver=solver, time_limit_ms=left)
        try:
            result = METHODS[name](attempt, model)
        except ValueError as exc:
            if i == 0 and names_a_field(exc):
                raise  # bad input: the caller must see the field named
            why = f"{type(exc).__name__}: {exc}"
            first_exc = exc if i == 0 else first_exc
        except Exception as exc:  # a backend crash or a bug: try the next attempt
            why = f"{type(exc).__name__}: {exc}"
            first_exc = exc if i == 0 else first_exc
        else:
            why = failure_of(result)
            if why is None:
                if failed:
                    _record_fallback(result, failed, name, solver)
                return result
        failed.append({"method": name, "solver": solver, "reason": why[:300]})
    summary = "; ".join(f"{_label(f['method'], f['solver'])}: {f['reason']}" for f in failed)
    if first_exc is None or isinstance(first_exc, ValueError):
        # A failed result, or a ValueError that names no field (not the input's
        # contract): say what was tried rather than pass on a bare internal message.
        raise RuntimeError(f"no solver succeeded ({summary})") from first_exc
    if len(failed) > 1:
        first_exc.add_note(f"fallbacks tried: {summary}")
    raise first_exc  # a bug keeps its type (the service logs it and answers 500)


REQUEST_FIELDS = ("centerline", "instrument", "anchor", "contacts", "friction", "smoothing",
                  "method", "solver", "time_limit_ms")


def names_a_field(exc: Exception) -> bool:
    """Whether a ``ValueError`` follows the bad-input contract: its message starts with
    a request field (``"contacts.max_forces: ..."``). ``LinAlgError`` never does."""
    if isinstance(exc, np.linalg.LinAlgError):
        return False
    head = str(exc).split(":", 1)[0] if ":" in str(exc) else ""
    root = head.split(".", 1)[0].split("[", 1)[0]
    return root in REQUEST_FIELDS and " " not in head


def _label(method: str, solver: str | None) -> str:
    return f"{method!r}" + (f" (solver {solver!r})" if solver else "")


def _record_fallback(result: Result, failed: list[dict], name: str, solver: str | None) -> None:
    steps = "; ".join(f"{_label(f['method'], f['solver'])} failed ({f['reason']})"
                      for f in failed)
    result.warnings.append(f"solver: {steps}; fell back to {_label(name, solver)}")
    result.certificate = {**(result.certificate or {}), "fallback": failed}


LOAD_ERRORS: dict[str, str] = {}
_loaded = False


def load_methods() -> None:
    """Import the optional method modules once, so they register themselves.

    A module that fails to import is recorded in :data:`LOAD_ERRORS` (and its method
    stays unavailable) instead of breaking every estimate, ``known`` included.
    """
    global _loaded
    if _loaded:
        return
    import importlib

    for mod in ("solver.convex", "solver.paper", "solver.global_search"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                LOAD_ERRORS[mod] = f"{type(exc).__name__}: {exc}"
        except Exception as exc:  # a broken optional method must not take the others down
            LOAD_ERRORS[mod] = f"{type(exc).__name__}: {exc}"
    _loaded = True
