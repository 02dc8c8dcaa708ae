"""Run estimation methods on simulated cases and score them (tests and benchmarks).

A :class:`rodforce.solver.evaluation.synthetic.Case` carries the nonlinear simulator's ground
truth; this
module turns a (noisy) view of it into a :class:`rodforce.solver.problem.Problem`, runs a method
and scores the result with :mod:`rodforce.solver.evaluation.scoring`.
"""

from __future__ import annotations

import time

import numpy as np

from rodforce.solver.evaluation.scoring import FrameScore, score_frame
from rodforce.solver.methods.estimate import estimate
from rodforce.solver.problem import Anchor, Contacts, Friction, Problem, Result


def true_tangents(case) -> np.ndarray:
    """Unit tangents (K, d) of the simulated shape at the true contacts."""
    sim = case.sim
    t = np.stack(
        [np.interp(case.true_s_mm, sim.s_mm, sim.tangents[:, j]) for j in range(case.dim)], 1
    )
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def problem_from_case(
    case,
    points_mm: np.ndarray,
    *,
    method: str = "known",
    anchor: str = "free",
    max_forces: int | None = None,
    min_forces: int = 1,
    **problem_kw,
) -> Problem:
    """A Problem for ``case`` seen as ``points_mm`` (n, d), tip to base.

    ``anchor="known"`` gives the simulator's clamp (base position and tangent), as a
    registration or a clamp would. ``method="known"`` passes the true contact positions.
    """
    rod = case.rod
    anc = (
        Anchor("known", "base", np.asarray(rod.base_position_mm, float),
               np.asarray(rod.base_tangent, float))
        if anchor == "known"
        else Anchor("free")
    )
    contacts = (
        Contacts(known_positions_mm=tuple(float(s) for s in case.true_s_mm))
        if method == "known"
        else Contacts(max_forces=max_forces or 3, min_forces=min_forces)
    )
    return Problem(
        points_mm=points_mm,
        stiffness_table=np.asarray(case.ei_table, float),
        rest_points_mm=case.rest_points_mm,
        anchor=anc,
        contacts=contacts,
        friction=Friction(case.mu, "unknown"),
        method=method,
        **problem_kw,
    )


def score_result(case, result: Result) -> FrameScore:
    s_est = np.array([f.s_mm for f in result.forces])
    f_est = np.array([f.force_mN for f in result.forces]).reshape(len(s_est), case.dim)

    def ranges(name: str) -> np.ndarray:
        rows = [getattr(f, name) or (np.nan, np.nan) for f in result.forces]
        return np.array(rows, dtype=float).reshape(len(rows), 2)

    return score_frame(
        case.true_s_mm, case.true_forces_mN, s_est, f_est, true_tangents(case), result.time_ms,
        magnitude_ranges=ranges("ci95_range_mN"), position_ranges=ranges("s_ci95_range_mm"),
    )


def run_case(case, points_mm: np.ndarray, **kw) -> tuple[Result, FrameScore]:
    """Estimate on one view of a case and score it; time is wall time in ms."""
    t0 = time.perf_counter()
    result = estimate(problem_from_case(case, points_mm, **kw))
    result.time_ms = (time.perf_counter() - t0) * 1e3
    return result, score_result(case, result)


def missed_force_drop(case, points_mm: np.ndarray, result: Result, score: FrameScore
                      ) -> tuple[float, float] | None:
    """For a frame that got fewer forces than it has: how much the true support (true
    positions, ``known`` fit) lowers the residual of the count the method chose, in
    units of the count rule's σ², and the penalty that drop had to beat,
    ``(n_true − n_est) τ``. None when the count is not low or the result carries no
    residuals per count (``polished_rss_mm2`` of ``global``, ``rss_by_count_mm2`` of
    ``convex`` and ``paper``).

    A drop below the penalty means no rule at the method's false-alarm rate could have
    seen the missing force: a limit of the data, not of the search.
    """
    from rodforce.solver.model.count_rule import count_noise_variance

    cert = result.certificate or {}
    by_count = cert.get("polished_rss_mm2") or cert.get("rss_by_count_mm2")
    if score.n_est >= score.n_true or not by_count or "count_penalty" not in cert:
        return None
    rss = {int(k): float(v) for k, v in by_count.items()}
    if score.n_est not in rss:
        return None
    known, _ = run_case(case, points_mm, method="known")
    rss_true = known.rms_residual_mm**2 * len(points_mm)
    s2 = count_noise_variance({**rss, score.n_true: rss_true}, cert["noise_sigma_mm"],
                              np.size(points_mm), case.dim)
    return ((rss[score.n_est] - rss_true) / s2,
            (score.n_true - score.n_est) * float(cert["count_penalty"]))
