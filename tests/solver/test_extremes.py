"""Extremes of linear functions over cut ellipsoids (solver/uncertainty/extremes.py)."""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.solver.uncertainty.extremes import dual_bounds, interval, lower_ends


def test_lower_ends_are_the_intervals_lower_ends() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        M = rng.normal(size=(3, 3))
        S = M @ np.diag(10.0 ** rng.uniform(-3, 1, 3)) @ M.T + 1e-6 * np.eye(3)
        center = rng.normal(size=3) * 10
        G = rng.normal(size=(3, 3))
        h = G @ center + rng.uniform(-1.0, 5.0, 3)  # some cuts through the centre's side
        c = rng.normal(size=(16, 3))
        lo, _ = interval(S, center, 2.0, c, G, h, each=True)
        np.testing.assert_array_equal(lower_ends(S, center, 2.0, c, G, h), lo)


@pytest.mark.parametrize("equality", [False, True])
def test_dual_bounds_hold_the_maximum_and_come_close(equality) -> None:
    """A valid bound everywhere (never below the cut maximum, beyond the closed form's own
    rounding on sets this elongated), and without an equality close to it after the
    sweeps on most directions: what lets magnitude_range leave directions out. (With the
    rule F_t = 0 as an equality two sweeps leave it ~25 % above: valid, looser.)"""
    rng = np.random.default_rng(8 + equality)
    close = total = 0
    for _ in range(15):
        t = rng.normal(size=3)
        t /= np.linalg.norm(t)
        u = np.cross(t, rng.normal(size=3))
        u /= np.linalg.norm(u)
        P = np.linalg.inv((10.0 ** rng.uniform(-7, -4)) * np.outer(t, t)
                          + rng.uniform(0.5, 5) * (np.eye(3) - np.outer(t, t)))
        center = rng.uniform(5, 100) * u + rng.uniform(-0.2, 0.2) * 20 * t
        G, h = np.stack([t - 0.3 * u, -t - 0.3 * u]), np.zeros(2)
        A, b = (t[None], np.zeros(1)) if equality else (None, None)
        if equality:
            center = center - (center @ t) * t
        dirs = rng.normal(size=(40, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        _, hi = interval(np.linalg.inv(P), center, 2.0, dirs, G, h, A, b, P=P, each=True)
        bound = dual_bounds(P, center, 2.0, dirs, G, h, A, b)
        ok = np.isfinite(hi)
        assert np.all(bound[ok] >= hi[ok] - 1e-7 * (1 + np.abs(hi[ok])))
        close += int(np.sum(bound[ok] - hi[ok] < 1e-6 * (1 + np.abs(hi[ok]))))
        total += int(ok.sum())
    assert total > 400 and (equality or close >= 0.8 * total)
