"""Every method fitted under the frame's error model, one implementation for all.

The error model (:mod:`rodforce.solver.model.noise_model`) is white noise of the
points' model-free σ unless the request states one (``centerline.error_model``) or asks
for it to be estimated from the frame by REML (``{"kernel": "estimate"}``). Estimating
it needs the forces' columns as fixed effects, so a frame is solved in passes:

1. the method under white noise (the model-free σ of the points), as before;
2. REML of the error model with that support's columns and the anchor's as fixed effects
   (:func:`result_estimate`). White noise kept (the likelihood-ratio test fails): done, the
   first pass's answer stands;
3. otherwise the method again under the estimated model (generalized least squares:
   whitened data and design, the count rule and intervals under the same covariance);
4. the model re-estimated on that support: white there, the first pass's answer stands;
   moved (σ_c or ℓ by more than :data:`MOVED`), one more pass under it.

Sequence frames are fitted under their model by :func:`under_noise` too
(:mod:`rodforce.solver.methods.sequence_frames`); recordings and live sources estimate
theirs over frames (:mod:`rodforce.solver.methods.noise_recording`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from rodforce.solver.model.count_rule import count_penalty
from rodforce.solver.model.noise_model import (
    NoiseModel,
    SineBasis,
    estimate_noise,
    select_noise,
    subsets,
    whitening,
)
from rodforce.solver.model.rod import RodModel
from rodforce.solver.problem import Problem, Result

MAX_PASSES = 3
"""Solves of one frame at most (one white, up to two under an estimated model)."""
MOVED = 0.25
"""Relative change of σ_c or ℓ between passes that is worth another pass."""


def points_white(model: RodModel, source: str = "points",
                 lr_statistic: float | None = None) -> NoiseModel:
    """White noise of ``model``'s points' own model-free σ: the default (``points``), or
    what an estimate that kept white noise reports (``estimated``)."""
    return NoiseModel("white", float(model.cl.noise_sigma_mm), source=source,
                      lr_statistic=lr_statistic)


def under_noise(model: RodModel, noise: NoiseModel, basis: SineBasis | None = None) -> RodModel:
    """``model`` fitted under ``noise``: whitened when it has a correlated part; a
    stated white model sets the methods' σ to its ``white_mm``."""
    if noise.correlated:
        return model.with_noise(noise, whitening(noise, model.s, model.dim, basis))
    if noise.source == "request":
        out = model.with_noise(noise, None)
        out.cl = replace(model.cl, noise_sigma_mm=float(noise.white_mm))
        return out
    return model.with_noise(noise, None)


def result_evidence(model: RodModel, result: Result
                    ) -> tuple[np.ndarray, np.ndarray, float | None]:
    """What ``result`` tells of ``model``'s error (``model`` the white one, its rows not
    whitened): ``R`` (n, d) the points minus the force-independent offset (mm), ``A``
    (n*d, K*d) the design of its forces on its fitted shape, and the count rule's
    penalty τ, None when the forces were given (``known``)."""
    lin = (model.relinearize(np.asarray(result.fitted_points_mm, dtype=float))
           if result.fitted_points_mm is not None else model.first_linearization())
    s = np.sort([f.s_mm for f in result.forces])
    d = model.dim
    A = model.design(lin, s) if len(s) else np.zeros((model.n * d, 0))
    tau = None
    if result.method != "known":
        tau = (result.certificate or {}).get("count_penalty")
        tau = float(tau) if tau is not None else count_penalty(
            max(int(model.cl.length_mm), 2), d)
    return (model.y - model.offset(lin)).reshape(model.n, d), A, tau


def result_estimate(model: RodModel, result: Result, basis: SineBasis | None = None
                    ) -> tuple[NoiseModel, SineBasis]:
    """The error model of ``model``'s points with ``result``'s forces and the anchor's
    nuisance columns as fixed effects (:func:`result_evidence`).

    The forces of a search are not all taken as given: every subset of them competes,
    each with white and with correlated error
    (:func:`rodforce.solver.model.noise_model.select_noise`). A search under white noise
    adds forces that soak up a smooth error; without them the error shows. ``known``'s
    forces are given.
    """
    R, A, tau = result_evidence(model, result)
    if tau is None or A.shape[1] == 0:
        return estimate_noise(R, np.concatenate([A, model.N], 1), model.s, basis)
    choice, basis = select_noise(R, subsets(A.shape[1] // model.dim), A, model.N, model.s,
                                 tau, basis)
    return choice.noise, basis


def _moved(a: NoiseModel, b: NoiseModel) -> bool:
    if a.kernel != b.kernel:
        return True
    return (abs(b.correlated_mm - a.correlated_mm) > MOVED * a.correlated_mm
            or abs(b.correlation_length_mm - a.correlation_length_mm)
            > MOVED * a.correlation_length_mm)


SolveFn = Callable[[Problem, RodModel, "Result | None"], Result]


def solve_under_noise(problem: Problem, model: RodModel, solve: SolveFn,
                      first: Result | None = None) -> tuple[Result, RodModel, NoiseModel]:
    """Solve ``problem`` by ``solve(problem, model, first)`` under its error model
    (module docstring). ``first`` is a white-noise answer already made, reused as the
    first pass. Returns the answer, the model it was fitted under and the error model;
    later passes get the time left of ``problem.time_limit_ms``."""
    stated = problem.stated_noise()
    if stated is None:
        white = points_white(model)
        return solve(problem, model, first), model.with_noise(white, None), white
    if stated != "estimate":
        m = under_noise(model, stated)
        return solve(problem, m, None), m, stated
    t0 = time.perf_counter()
    white_result = solve(problem, model, first)
    noise, basis = result_estimate(model, white_result)
    white = points_white(model, "estimated", noise.lr_statistic)
    if not noise.correlated:
        return white_result, model.with_noise(white, None), white
    used, result, m = noise, white_result, model
    for k in range(1, MAX_PASSES):
        attempt = problem
        if problem.time_limit_ms is not None:
            left = problem.time_limit_ms - (time.perf_counter() - t0) * 1e3
            attempt = replace(problem, time_limit_ms=max(left, 0.25 * problem.time_limit_ms))
        m = under_noise(model, used, basis)
        result = solve(attempt, m, None)
        new, _ = result_estimate(model, result, basis)
        if not new.correlated:
            # On the support found under it, the correlated part is not significant:
            # the white answer stands.
            return white_result, model.with_noise(white, None), white
        if k == MAX_PASSES - 1 or not _moved(used, new):
            break
        used = new
    return result, m, used
