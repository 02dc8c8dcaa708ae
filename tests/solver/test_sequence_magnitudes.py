"""A contact's magnitude pooled along its span: the line fit and when it is refused."""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.solver.methods.sequence_magnitudes import MagnitudeTrack, pooled_force
from rodforce.solver.problem import Force


def _force(mag: float, lo: float, hi: float) -> Force:
    direction = np.array([0.6, 0.8])
    return Force(s_mm=50.0, position_mm=np.zeros(2), force_mN=mag * direction,
                 normal_mN=0.8 * mag, tangential_mN=0.6 * mag, ci95_mN=max(hi - mag, mag - lo),
                 ci95_range_mN=(lo, hi))


def test_a_ramp_measured_with_noise_is_recovered_at_the_target():
    rng = np.random.default_rng(3)
    frames = np.arange(8)
    true = 100.0 + 5.0 * frames
    errs_own, errs_pooled, covered, pooled = [], [], [], []
    for _ in range(400):
        m = true + rng.normal(0.0, 4.0, 8)
        track = MagnitudeTrack(frames, m, np.full(8, 16.0))
        t = 3
        f, ok = pooled_force(_force(m[t], m[t] - 7.84, m[t] + 7.84), track, t)
        pooled.append(ok)
        errs_own.append(abs(m[t] - true[t]))
        errs_pooled.append(abs(f.magnitude_mN - true[t]))
        lo, hi = f.ci95_range_mN
        covered.append(lo <= true[t] <= hi)
    assert np.mean(pooled) >= 0.99  # the line test refuses 0.1 % of true lines
    # an 8-point line at an inner frame: variance 1/8 + x̄²/Sxx of one frame's ≈ 0.14
    assert np.mean(errs_pooled) < 0.5 * np.mean(errs_own)
    assert 0.9 <= np.mean(covered) <= 0.99


def test_the_force_keeps_its_direction_and_parts_in_proportion():
    m = np.array([90.0, 100.0, 110.0, 120.0])
    track = MagnitudeTrack(np.arange(4), m, np.full(4, 25.0))
    own = _force(104.0, 94.0, 114.0)
    f, ok = pooled_force(own, track, 1)
    assert ok
    assert f.magnitude_mN == pytest.approx(100.0, rel=1e-9)
    np.testing.assert_allclose(f.force_mN / f.magnitude_mN, [0.6, 0.8])
    assert f.normal_mN == pytest.approx(80.0) and f.tangential_mN == pytest.approx(60.0)
    lo, hi = f.ci95_range_mN
    assert lo < 100.0 < hi and hi - lo < 20.0


def test_a_load_step_inside_the_span_keeps_the_frames_own_magnitude():
    m = np.array([50.0, 51.0, 49.0, 50.0, 150.0, 151.0, 149.0, 150.0])
    track = MagnitudeTrack(np.arange(8), m, np.full(8, 4.0))
    own = _force(150.0, 146.0, 154.0)
    f, ok = pooled_force(own, track, 4)
    assert not ok and f is own


@pytest.mark.parametrize("variances", [[4.0, 4.0, np.inf], [4.0, 4.0]])
def test_too_few_frames_keep_the_frames_own_magnitude(variances):
    n = len(variances)
    track = MagnitudeTrack(np.arange(n), np.full(n, 100.0), np.array(variances))
    own = _force(101.0, 97.0, 105.0)
    assert pooled_force(own, track, 0) == (own, False)


def test_a_pooled_interval_no_narrower_than_the_frames_own_is_not_used():
    # three frames, extrapolated to the last: Student's t on one degree of freedom
    track = MagnitudeTrack(np.arange(3), np.array([100.0, 104.0, 109.0]), np.full(3, 4.0))
    own = _force(109.0, 105.0, 113.0)
    assert pooled_force(own, track, 2) == (own, False)
