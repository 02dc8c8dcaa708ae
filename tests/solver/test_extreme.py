"""Honest intervals where the data cannot tell: dead loads nearly along the wire, bent
42–136° (rodforce.solver.evaluation.extreme), against the nonlinear simulator."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rodforce.solver.evaluation.extreme import BEND_RANGE_DEG, dead_load_cases
from rodforce.solver.evaluation.runs import run_case


def _covered(cases, mu, sigma_mm, seed):
    rng = np.random.default_rng(seed)
    hits, flags, errors = [], [], []
    for case in cases:
        case = replace(case, mu=mu)
        pts = case.noisy_points(sigma_mm, rng) if sigma_mm > 0 else case.sim.points_mm
        res, _ = run_case(case, pts, method="known")
        for force, true in zip(res.forces, case.true_forces_mN, strict=True):
            mag = float(np.linalg.norm(true))
            lo, hi = force.ci95_range_mN
            hits.append(lo <= mag <= hi)
            flags.append(force.identifiable)
            errors.append(abs(force.magnitude_mN - mag) / mag)
    return np.array(hits), np.array(flags), np.array(errors)


def test_cases_are_extreme() -> None:
    cases = dead_load_cases(5, 4)
    assert all(BEND_RANGE_DEG[0] <= c.bend_deg <= BEND_RANGE_DEG[1] for c in cases)
    assert [len(c.true_s_mm) for c in cases] == [1, 2, 1, 2]


@pytest.mark.slow
@pytest.mark.parametrize("mu", [None, 0.3])
def test_magnitude_intervals_cover_at_least_90_percent(mu) -> None:
    """0.1 mm noise, known positions, free anchor, one or two loads: the intervals cover
    >= 90 % of the true magnitudes, with the friction rule the loads break (0.3) or none;
    where two loads push along nearly the same line and the split is off by more than
    half, the force is marked not identifiable rather than given a narrow interval."""
    hits, flags, errors = _covered(dead_load_cases(2027, 16), mu, 0.1, 3)
    print(f"mu {mu}: coverage {100 * hits.mean():.1f} % of {len(hits)}, "
          f"mean error {100 * errors.mean():.1f} %, not identifiable {np.sum(flags == False)}")  # noqa: E712
    assert len(hits) == 24
    assert hits.mean() >= 0.90
    assert np.all(flags[errors > 0.5] == False)  # noqa: E712


@pytest.mark.slow
def test_noise_free_intervals_hold_the_model_error() -> None:
    """Without noise the only error is the model's: one load's intervals still cover it.
    (Two loads along one line, noise-free, are covered 58 %: their split errs by ~1 %,
    more than the model's error on one force; docs/method.md.)"""
    hits, _, _ = _covered(dead_load_cases(2028, 8, two_forces=False), None, 0.0, 0)
    assert hits.mean() >= 0.90
