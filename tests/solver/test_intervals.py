"""Magnitude intervals: the range of |F| over the profile set, the model's own error, the
hull where the data contradict the friction rule (rodforce.solver.uncertainty.intervals)."""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.solver.uncertainty import intervals
from rodforce.solver.uncertainty.extremes import interval, lower_ends
from rodforce.solver.uncertainty.intervals import (
    COVER_COS,
    MAGNITUDE_DIRECTIONS,
    MODEL_ERROR_FRACTION,
    _nearest,
    hull,
    magnitude_range,
    model_error_mN,
    with_model_error,
)


@pytest.mark.parametrize("d", [2, 3])
def test_directions_cover_the_sphere_within_the_stated_angle(d) -> None:
    u = np.random.default_rng(0).normal(size=(100_000, d))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    nearest = np.max(u @ MAGNITUDE_DIRECTIONS[d].T, axis=1)
    assert nearest.min() >= COVER_COS[d]


def _points_inside(S, center, r2, G, h, rng, count=200_000):
    """Points filling the ellipsoid (uniform in its ball image) that satisfy G x ≤ h."""
    d = len(center)
    L = np.linalg.cholesky(np.linalg.inv(S))
    u = rng.normal(size=(count, d))
    u *= (rng.uniform(size=(count, 1)) ** (1 / d)) / np.linalg.norm(u, axis=1, keepdims=True)
    x = center + np.sqrt(r2) * u @ L.T
    return x[np.all(x @ G.T <= h + 1e-12, axis=1)] if len(G) else x


@pytest.mark.parametrize("d", [2, 3])
def test_range_of_the_magnitude_holds_every_point_of_the_set(d) -> None:
    """Sampled points of the set, cut by a friction-like cone, have |F| inside the range,
    and the range's ends are near the sampled extremes (it is not merely wide)."""
    rng = np.random.default_rng(7 + d)
    checked = 0
    for _ in range(30):
        M = rng.normal(size=(d, d))
        # elongated sets, as a barely observable tangential part gives
        S = M @ np.diag(10.0 ** rng.uniform(-3, 1, d)) @ M.T + 1e-6 * np.eye(d)
        center = rng.normal(size=d) * 3
        r2 = float(rng.uniform(0.5, 4.0))
        t = rng.normal(size=d)
        t /= np.linalg.norm(t)
        n = rng.normal(size=d)
        n -= (n @ t) * t
        n /= np.linalg.norm(n)
        G = np.stack([t - 0.3 * n, -t - 0.3 * n]) if rng.uniform() < 0.5 else np.zeros((0, d))
        h = np.zeros(len(G))
        x = _points_inside(S, center, r2, G, h, rng)
        if len(x) < 1000:
            continue
        checked += 1
        norms = np.linalg.norm(x, axis=1)
        c_hat = x[0] / np.linalg.norm(x[0])
        lo, hi = magnitude_range(S, center, r2, c_hat, G, h, inside=x[0])
        assert lo <= norms.min() + 1e-9 and hi >= norms.max() - 1e-9
        span = norms.max() - norms.min()
        assert lo >= norms.min() - 0.05 * span - 1e-3
        assert hi <= norms.max() / COVER_COS[d] + 0.05 * span + 1e-3
    assert checked >= 15


def test_model_error_adds_in_quadrature() -> None:
    mags = np.array([100.0, 10.0])
    got = with_model_error(np.array([[99.0, 101.0], [10.0, 10.0]]), mags, np.array([0.5, 2.0]))
    assert got[0, 1] - 100.0 == pytest.approx(np.hypot(1.0, 0.5))
    assert 10.0 - got[1, 0] == pytest.approx(2.0)  # a zero-width interval gets the model's
    assert got[1, 1] - 10.0 == pytest.approx(2.0)
    assert np.all(with_model_error(np.array([[0.5, 2.0]]), np.array([1.0]),
                                   np.array([3.0]))[:, 0] == 0.0)


def test_model_error_is_a_fraction_of_the_largest_force() -> None:
    got = model_error_mN(np.array([100.0, 10.0]))
    assert np.allclose(got, MODEL_ERROR_FRACTION * 100.0)
    assert model_error_mN(np.zeros(0)).shape == (0,)


def test_hull_holds_both() -> None:
    a = np.array([[1.0, 2.0], [5.0, 6.0]])
    b = np.array([[1.5, 3.0], [4.0, 5.5]])
    assert np.array_equal(hull(a, b), [[1.0, 3.0], [4.0, 6.0]])


def _every_kept_direction(S, center, r2, c_hat, G, h, inside):
    """magnitude_range's ends with every kept direction solved in one pass (and in 3D the
    same refinement of the lower end), the definition the passes must reproduce."""
    d = len(c_hat)
    P = np.linalg.inv(S)
    grid = MAGNITUDE_DIRECTIONS[d]
    both = np.vstack([c_hat, grid])
    half = np.sqrt(r2 * np.maximum(np.einsum("ca,ab,cb->c", both, P, both), 0.0))
    upper = grid @ center + half[1:]
    keep = (upper > np.linalg.norm(inside)) | (grid @ inside > c_hat @ center - half[0])
    c = np.vstack([c_hat, grid[keep]])
    lo, hi = interval(S, center, r2, c, G, h, P=P, each=True)
    top = max(float(np.max(hi[1:], initial=-np.inf)),
              float(np.max(upper[~keep], initial=-np.inf)))
    lo_best = float(np.max(lo))
    if lo_best > 0.0 and int(np.argmax(lo)) > 0 and d == 3:
        lo_best = _nearest(S, center, r2, c[int(np.argmax(lo))], lo_best, G, h, None, None,
                           P, 0)
    return max(lo_best, 0.0), max(top / COVER_COS[d], float(hi[0]), 0.0)


@pytest.mark.parametrize("scale", [3.0, 30.0, 300.0])
def test_two_passes_give_the_one_pass_range(scale) -> None:
    """Skipping the directions that cannot matter changes no end: small sets far from 0
    (most directions skipped), large ones around it (few skipped), cut by a cone."""
    rng = np.random.default_rng(int(scale))
    for _ in range(40):
        M = rng.normal(size=(2, 2))
        S = M @ np.diag(10.0 ** rng.uniform(-3, 1, 2)) @ M.T + 1e-6 * np.eye(2)
        r2 = float(rng.uniform(0.5, 4.0))
        t = rng.normal(size=2)
        t /= np.linalg.norm(t)
        n = np.array([-t[1], t[0]])
        # The centre inside the friction cone |t·x| ≤ 0.3 n·x, the estimate there too.
        center = scale * (n + rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 0.3) * t)
        G = np.stack([t - 0.3 * n, -t - 0.3 * n]) if rng.uniform() < 0.8 else np.zeros((0, 2))
        h = np.zeros(len(G))
        c_hat = center / np.linalg.norm(center)
        want = _every_kept_direction(S, center, r2, c_hat, G, h, center)
        got = magnitude_range(S, center, r2, c_hat, G, h, P=np.linalg.inv(S), inside=center)
        assert got == want



@pytest.mark.parametrize("nearest", [intervals.NEAREST_FIRST, 1])
@pytest.mark.parametrize("sliding", [None, 1.0])
def test_dual_bounds_leave_the_3d_range_as_solving_every_direction(sliding, nearest,
                                                                   monkeypatch) -> None:
    """3D sets long along the tangent (a barely observable tangential part), cut by the
    inner friction cone |t·F| ≤ μ u·F and a sliding sign: the directions the dual bounds
    drop change neither end, also when only the nearest direction is solved first (the
    top then lies among the bounded ones)."""
    monkeypatch.setattr(intervals, "NEAREST_FIRST", nearest)
    rng = np.random.default_rng(31 if sliding is None else 32)
    checked = 0
    for _ in range(12):
        t = rng.normal(size=3)
        t /= np.linalg.norm(t)
        u = np.cross(t, rng.normal(size=3))
        u /= np.linalg.norm(u)
        w = np.cross(t, u)
        # Information: little along t, much across it (the shape sees the normal part).
        S = (10.0 ** rng.uniform(-8, -5)) * np.outer(t, t) + rng.uniform(0.5, 5) * (
            np.outer(u, u) + rng.uniform(0.3, 3) * np.outer(w, w))
        mag = 10.0 ** rng.uniform(-0.5, 2.0)  # down to sets larger than |F|
        center = mag * u + rng.uniform(-0.2, 0.2) * mag * t
        G = np.stack([t - 0.3 * u, -t - 0.3 * u])
        if sliding is not None:
            G = np.vstack([G, -sliding * t])
            center = mag * u + rng.uniform(0.0, 0.2) * mag * t
        h = np.zeros(len(G))
        r2 = float(10.0 ** rng.uniform(0.0, 1.5))
        c_hat = center / np.linalg.norm(center)
        want = _every_kept_direction(S, center, r2, c_hat, G, h, center)
        got = magnitude_range(S, center, r2, c_hat, G, h, P=np.linalg.inv(S), inside=center)
        assert got == want
        checked += 1
    assert checked == 12


def _nearest_one_ring_at_a_time(S, center, r2, u, value, G, h, P, rounds=4):
    """The lower end's pattern search solving one ring per round (the definition)."""
    radius = np.deg2rad(19.0)
    for _ in range(rounds):
        cand = intervals._around(u, radius)
        lo = lower_ends(S, center, r2, cand, G, h, None, None, P)
        lo = np.where(np.isfinite(lo), lo, -np.inf)
        j = int(np.argmax(lo))
        if lo[j] > value:
            u, value = cand[j], float(lo[j])
        else:
            radius /= 2.0
    return value


def test_refinement_with_rings_solved_ahead_takes_the_same_path() -> None:
    rng = np.random.default_rng(44)
    moved = 0
    for _ in range(25):
        M = rng.normal(size=(3, 3))
        S = M @ np.diag(10.0 ** rng.uniform(-3, 1, 3)) @ M.T + 1e-6 * np.eye(3)
        P = np.linalg.inv(S)
        center = rng.normal(size=3) * 20
        n = center / np.linalg.norm(center)
        t = rng.normal(size=3)
        t -= (t @ n) * n  # the centre inside the cone |t·F| ≤ 0.3 n·F
        t /= np.linalg.norm(t)
        G = np.stack([t - 0.3 * n, -t - 0.3 * n])
        h = np.zeros(2)
        u = center / np.linalg.norm(center) + rng.normal(size=3) * 0.2
        u /= np.linalg.norm(u)
        start = float(lower_ends(S, center, 2.0, u[None], G, h, None, None, P)[0])
        want = _nearest_one_ring_at_a_time(S, center, 2.0, u, start, G, h, P)
        got = _nearest(S, center, 2.0, u, start, G, h, None, None, P, 0)
        assert got == want
        moved += want > start
    assert moved >= 5  # the search moved on most sets: the path is exercised
