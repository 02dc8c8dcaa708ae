"""One entry point for every estimation method: :func:`estimate`.

``estimate(problem)`` checks the problem (:meth:`Problem.validate`), prepares the
centerline and the rod model once, chooses the method (``auto``: ``known`` when
positions are given, else the first method for unknown positions that suits the frame,
see :data:`~rodforce.solver.methods.common.AUTO_UNSUITED`) and runs it through the one
fallback chain (:func:`fallback_chain`). Methods register themselves in
:data:`~rodforce.solver.methods.common.METHODS` when their module is imported
(:func:`load_methods`).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from rodforce.constraints.bounds import SearchRange
from rodforce.errors import InputError, LimitExceeded
from rodforce.solver.methods.common import (  # noqa: F401  (build_model re-exported)
    AUTO_UNSUITED,
    METHODS,
    build_model,
    point_noise_mm,
)
from rodforce.solver.methods.input_checks import input_notes, orient, output_notes
from rodforce.solver.methods.noise import solve_under_noise
from rodforce.solver.model.grid import candidate_grid
from rodforce.solver.model.rod import RodModel
from rodforce.solver.problem import Problem, Result

UNKNOWN_POSITION_METHODS = ("global", "convex", "paper")
"""``auto``'s choice for unknown positions, in order of preference."""
METHOD_MODULES = tuple(f"rodforce.solver.methods.{m}"
                       for m in ("known", "global_search", "convex", "paper"))
"""The modules that register the methods (imported by :func:`load_methods`)."""


def choose_method(problem: Problem, model: RodModel) -> tuple[str, str | None]:
    """The method to run and, when ``auto`` passed over a method, a warning saying why."""
    if problem.method != "auto":
        if problem.method not in METHODS:
            raise InputError("method", f"{problem.method!r} is not available (available: "
                             f"{', '.join(sorted(METHODS)) or 'none'})" + _load_note())
        return problem.method, None
    if problem.contacts.known_positions_mm:
        return "known", None
    available = [m for m in UNKNOWN_POSITION_METHODS if m in METHODS]
    if not available:
        raise InputError("method", "no method for unknown contact positions is available"
                         + _load_note())
    first = available[0]
    why = AUTO_UNSUITED[first](problem, model) if first in AUTO_UNSUITED else None
    if why is None or len(available) == 1:
        return first, None
    return available[1], f"method: auto fell back from {first!r} to {available[1]!r} ({why})"


def check_grid_size(problem: Problem, length_mm: float) -> None:
    """Raise :class:`LimitExceeded` when the search grid of ``problem`` on an instrument
    of ``length_mm`` has more than ``problem.max_grid_candidates`` candidates."""
    rng = SearchRange.for_instrument(problem.contacts.search_range_mm, length_mm)
    count = len(candidate_grid(rng, problem.contacts.grid_spacing_mm))
    if count > problem.max_grid_candidates:
        raise LimitExceeded("contacts.grid_spacing_mm", count, "grid candidates",
                            problem.max_grid_candidates, "max_grid_candidates",
                            "use a coarser grid_spacing_mm or a shorter search_range_mm")


def _load_note() -> str:
    why = "; ".join(f"{m}: {e}" for m, e in LOAD_ERRORS.items())
    return f" ({why})" if why else ""


def estimate(problem: Problem) -> Result:
    """Estimate the contact forces of one frame.

    Parameters
    ----------
    problem : Problem
        The frame and its settings (mm, mN, N·mm²).

    Returns
    -------
    Result
        Forces, fit quality, what solved it, warnings.

    Raises
    ------
    rodforce.errors.InputError
        Bad input; ``.field`` names the request field.
    RuntimeError
        Every attempt of the fallback chain failed (the message lists them).
    """
    return estimate_with_model(problem)[0]


def estimate_with_model(problem: Problem) -> tuple[Result, RodModel]:
    """:func:`estimate`, with the rod model the answer was fitted on (oriented as the
    answer's points, under its error model): for callers that go on with the frame's
    rows, such as the pooled error-model estimate."""
    load_methods()  # first call only: imports are not the frame's time
    t0 = time.perf_counter()
    problem.validate()
    o = orient(problem)
    problem, model = o.problem, o.model
    notes = o.notes + input_notes(problem, model)
    method, note = choose_method(problem, model)
    if method != "known" and problem.max_grid_candidates is not None:
        check_grid_size(problem, model.cl.length_mm)
    result, model, noise = solve_under_noise(
        problem, model, lambda p, m, first: solve_with_fallback(p, m, method, first=first),
        first=o.known if method == "known" else None)
    result.error_model = noise.to_dict()
    if note:
        result.warnings.append(note)
    result.warnings += notes + o.check(result) + output_notes(result)
    result.point_noise_mm = point_noise_mm(model)
    result.point_order, result.point_order_source = o.point_order, o.source
    result.time_ms = (time.perf_counter() - t0) * 1e3
    return result, model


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


def solve_with_fallback(problem: Problem, model: RodModel, method: str,
                        first: Result | None = None) -> Result:
    """Run ``method``; if it fails, the next attempt of :func:`fallback_chain`.

    ``first``, when given, is the request's own attempt already made (``method`` run on
    ``problem`` and ``model``); it is judged like any attempt instead of being run again.

    A failure is an exception other than :class:`~rodforce.errors.InputError`, or a
    result that :func:`failure_of` rejects. Bad input raised by the request's own method
    is the caller's to see; raised by a fallback (whose settings differ), a failure.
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
            result = first if i == 0 and first is not None else METHODS[name](attempt, model)
        except InputError as exc:
            if i == 0:
                raise  # bad input: the caller must see the field named
            why = f"{type(exc).__name__}: {exc}"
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


def _label(method: str, solver: str | None) -> str:
    return f"{method!r}" + (f" (solver {solver!r})" if solver else "")


def _record_fallback(result: Result, failed: list[dict], name: str, solver: str | None) -> None:
    steps = "; ".join(f"{_label(f['method'], f['solver'])} failed ({f['reason']})"
                      for f in failed)
    result.warnings.append(f"solver: {steps}; fell back to {_label(name, solver)}")
    result.certificate = {**(result.certificate or {}), "fallback": failed}


def warm_up() -> None:
    """Import the methods, run CVXPY + Clarabel once and load the compiled search kernels,
    so that no request pays for the imports and the first compile (a service calls this
    before it reports ready).

    Raises whatever the import or the solve raises.
    """
    load_methods()
    import cvxpy as cp

    x = cp.Variable(2)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x - np.array([1.0, 2.0]))), [x >= 0])
    prob.solve(solver=cp.CLARABEL)
    from rodforce.solver import search

    search.warm_up()  # the exact search's compiled kernels, every dimension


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

    for mod in METHOD_MODULES:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                LOAD_ERRORS[mod] = f"{type(exc).__name__}: {exc}"
        except Exception as exc:  # a broken optional method must not take the others down
            LOAD_ERRORS[mod] = f"{type(exc).__name__}: {exc}"
    _loaded = True
