"""Honest intervals where the data cannot tell: dead loads nearly along the wire, bent
42–136° (rodforce.solver.evaluation.extreme), against the nonlinear simulator."""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.solver.evaluation.extreme import (
    BEND_RANGE_DEG,
    dead_load_cases,
    interval_outcomes,
)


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
    out = interval_outcomes(dead_load_cases(2027, 16), mu, 0.1, 3)
    hits, errors = out["covered"], out["relative_error"]
    print(f"mu {mu}: coverage {100 * hits.mean():.1f} % of {len(hits)}, mean error "
          f"{100 * errors.mean():.1f} %, not identifiable {np.sum(~out['identifiable'])}")
    assert len(hits) == 24
    assert hits.mean() >= 0.90
    assert not np.any(out["identifiable"][errors > 0.5])


@pytest.mark.slow
def test_noise_free_intervals_hold_the_model_error() -> None:
    """Without noise the only error is the model's: the intervals still cover it, for
    two loads along one line too (their split errs by ~2 %: the resolution floor of the
    noise, not the model's residual, sets their width)."""
    out = interval_outcomes(dead_load_cases(2028, 8), None, 0.0, 0)
    assert len(out["covered"]) == 12
    assert out["covered"].mean() >= 0.90
