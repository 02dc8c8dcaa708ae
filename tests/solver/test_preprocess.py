"""Preprocessing: the cached Savitzky–Golay filter is scipy's, to rounding."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import savgol_filter

from rodforce.solver.model.preprocess import savgol_interp


@pytest.mark.parametrize(("n", "win", "order", "d"),
                         [(532, 21, 3, 2), (532, 9, 2, 3), (100, 99, 3, 2), (30, 5, 2, 2),
                          (532, 75, 4, 3), (12, 11, 4, 2)])
def test_savgol_interp_equals_scipy(n, win, order, d) -> None:
    x = np.random.default_rng(n + win).normal(size=(n, d)).cumsum(0)
    ref = savgol_filter(x, win, order, axis=0, mode="interp")
    out = savgol_interp(x, win, order)
    assert np.max(np.abs(out - ref)) <= 1e-11 * np.max(np.abs(ref))
    # Cached operators must not leak state between calls with other data.
    y = x[::-1].copy()
    assert np.allclose(savgol_interp(y, win, order),
                       savgol_filter(y, win, order, axis=0, mode="interp"), rtol=0, atol=1e-9)
