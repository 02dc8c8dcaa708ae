"""Method ``paper`` (Gauss–Newton on [F, s], adaptive constraint matrix) vs the simulator."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rodforce.constraints import ConstraintSet
from rodforce.solver.evaluation.runs import problem_from_case
from rodforce.solver.fit.gauss_newton import gauss_newton, initial_forces
from rodforce.solver.methods.estimate import build_model, estimate
from tests.helpers import ONE_TWO, accuracy_summary, report

SEED = 505


@pytest.mark.slow
def test_paper_accuracy_one_and_two_forces(cases):
    """The issue's criteria on the same 80 frames as ``convex``."""
    summ = accuracy_summary(cases, ONE_TWO, method="paper")
    report("paper 1-2 forces", summ)
    assert summ.count_right_rate >= 0.85
    assert summ.mean_position_error() <= 3.0
    assert summ.mean_relative_pct(min_mN=50.0) <= 10.0
    assert summ.mean_magnitude_error() <= 20.0


def test_paper_reports_its_steps(cases):
    _, prob, _, _ = _setup(cases, sigma=0.1)
    res = estimate(prob)
    assert res.iterations > 0 and res.method == "paper"
    assert res.certificate["starts_per_count"] > 1


def _setup(cases, sigma=0.0, family="planar", index=0, **contacts):
    case = cases(SEED, index + 1, family)[index]
    pts = case.sim.points_mm if sigma == 0 else case.noisy_points(
        sigma, np.random.default_rng(3))
    prob = problem_from_case(case, pts, method="paper")
    if contacts:
        prob = replace(prob, contacts=replace(prob.contacts, **contacts))
    model = build_model(prob)
    return case, prob, model, ConstraintSet.from_problem(prob, model.cl.length_mm)


def test_gauss_newton_finds_true_positions_noise_free(cases):
    for index in range(3):
        case, _, model, cs = _setup(cases, index=index)
        lin = model.first_linearization()
        s0 = cs.search_range.clip(case.true_s_mm + 4.0)
        if not cs.spacing.feasible_support(s0):
            continue
        F0, sign = initial_forces(model, lin, s0, cs)
        first = gauss_newton(model, lin, s0, F0, cs, sign, max_steps=0)
        run = gauss_newton(model, lin, s0, F0, cs, case.sliding_sign)
        assert run.rss <= first.rss
        np.testing.assert_allclose(run.s_mm, case.true_s_mm, atol=0.5)


def test_binding_spacing_and_friction_are_kept(cases):
    """Spacing wider than the true gap binds: GN stays on it, and friction holds."""
    case, _, model, cs = _setup(cases, sigma=0.1, index=1)
    gap = float(np.diff(case.true_s_mm)[0]) if len(case.true_s_mm) > 1 else 20.0
    _, _, model, cs = _setup(cases, sigma=0.1, index=1, min_spacing_mm=gap + 8.0)
    lin = model.first_linearization()
    mid = float(np.mean(case.true_s_mm))
    s0 = cs.search_range.clip(np.array([mid - gap / 2 - 5.0, mid + gap / 2 + 5.0]))
    F0, sign = initial_forces(model, lin, s0, cs)
    run = gauss_newton(model, lin, s0, F0, cs, sign)
    assert np.diff(run.s_mm)[0] >= gap + 8.0 - 1e-6
    t = model.tangents_at(lin, run.s_mm)
    assert cs.friction.violation(run.forces_mN, t) <= 1e-6
    assert cs.sliding.violation(run.forces_mN, t) <= 1e-6


def test_known_sliding_direction(cases):
    case, prob, _, _ = _setup(cases, sigma=0.1)
    sliding = "inserting" if case.sliding_sign > 0 else "retracting"
    res = estimate(replace(prob, friction=replace(prob.friction, sliding=sliding)))
    assert all(case.sliding_sign * f.tangential_mN >= -1e-9 for f in res.forces)
    assert max(res.constraint_violation.values()) <= 1e-6


def test_time_limit(cases):
    _, prob, _, _ = _setup(cases, sigma=0.1)
    res = estimate(replace(prob, time_limit_ms=1.0))
    assert res.status == "time_limit"
    assert res.forces


@pytest.mark.parametrize("field,contacts", [
    ("contacts.min_forces", {"min_forces": 3, "max_forces": 1}),
    ("contacts.search_range_mm", {"search_range_mm": (0.0, 400.0)}),
])
def test_bad_requests(cases, field, contacts):
    _, prob, _, _ = _setup(cases)
    with pytest.raises(ValueError, match=f"^{field}"):
        estimate(replace(prob, contacts=replace(prob.contacts, **contacts)))
