"""The window searches of the sequence method against brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rodforce.solver.search.window import best_path, best_span, best_track_path, running_min


def test_running_min_matches_a_direct_minimum():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(9, 7))
    for axis in (0, 1):
        for r in (0, 1, 3):
            m, off = running_min(v, r, axis)
            for idx in np.ndindex(v.shape):
                lo, hi = max(idx[axis] - r, 0), min(idx[axis] + r, v.shape[axis] - 1)
                sl = list(idx)
                sl[axis] = slice(lo, hi + 1)
                assert m[idx] == pytest.approx(v[tuple(sl)].min())
                src = list(idx)
                src[axis] += off[idx]
                assert v[tuple(src)] == m[idx] and abs(off[idx]) <= r


def _pairs(M, rng):
    c = np.full((M, M), np.inf)
    iu = np.triu_indices(M, 1)
    c[iu] = rng.uniform(-5, 10, len(iu[0]))
    return c


def test_best_path_is_the_brute_force_optimum():
    rng = np.random.default_rng(1)
    for _ in range(10):
        M, W, r = 6, 3, 1
        costs = [_pairs(M, rng) for _ in range(W)]
        p = best_path(costs, [r] * (W - 1))
        states = list(zip(*np.nonzero(np.isfinite(costs[0])), strict=True))
        best = min(
            sum(costs[f][a[f]] for f in range(W))
            for a in itertools.product(states, repeat=W)
            if all(abs(a[f][k] - a[f + 1][k]) <= r for f in range(W - 1) for k in range(2)))
        assert p.cost == pytest.approx(best)
        assert p.cost == pytest.approx(sum(costs[f][tuple(p.supports[f])] for f in range(W)))


def test_best_span_is_the_maximum_sum_run():
    assert best_span(np.array([1.0, 9.0, 0.0, 8.0, 1.0]), 2.0) == (1, 3, 11.0)
    assert best_span(np.array([1.0, 1.0]), 2.0)[:2] == (-1, -1)


def _value(path, c0, c1, c2, kappa, tau, r):
    """The window cost of a path of states, births matched monotonically within r."""
    def fc(n, s):
        return c0[n] if not s else (c1[n][s[0]] + kappa if len(s) == 1
                                    else c2[n][s] + 2 * kappa)

    def births(a, b):
        best = len(b)
        for k in range(min(len(a), len(b)) + 1):
            for sa in itertools.combinations(range(len(a)), k):
                for sb in itertools.combinations(range(len(b)), k):
                    if all(abs(a[x] - b[y]) <= r for x, y in zip(sa, sb, strict=True)):
                        best = min(best, len(b) - k)
        return best

    v = fc(0, path[0]) + tau * len(path[0])
    for n in range(1, len(path)):
        v += fc(n, path[n]) + tau * births(path[n - 1], path[n])
    return v


@pytest.mark.parametrize("W", [3, 4])
def test_track_path_is_the_brute_force_optimum(W):
    rng = np.random.default_rng(W)
    M, kappa, tau, r = (5 if W == 3 else 4), 1.0, 3.0, 1
    states = [()] + [(j,) for j in range(M)] + [(i, j) for i in range(M)
                                                   for j in range(i + 1, M)]
    for _ in range(8 if W == 3 else 2):
        c0 = list(rng.uniform(5, 15, W))
        c1 = [rng.uniform(0, 12, M) for _ in range(W)]
        c2 = [_pairs(M, rng) for _ in range(W)]
        p = best_track_path(c0, c1, c2, [r] * (W - 1), kappa, tau)
        best = min(_value(s, c0, c1, c2, kappa, tau, r)
                   for s in itertools.product(states, repeat=W))
        assert p.cost == pytest.approx(best)
        assert _value(tuple(p.supports), c0, c1, c2, kappa, tau, r) == pytest.approx(p.cost)
        # a label kept from one frame to the next moved by at most r
        for n in range(1, W):
            for lab, i in zip(p.labels[n], p.supports[n], strict=True):
                if lab in p.labels[n - 1]:
                    assert abs(p.supports[n - 1][p.labels[n - 1].index(lab)] - i) <= r


def test_track_path_respects_the_count_bounds():
    rng = np.random.default_rng(5)
    M, W = 6, 4
    c0 = [0.0] * W  # no force is cheapest...
    c1 = [rng.uniform(5, 9, M) for _ in range(W)]
    c2 = [_pairs(M, rng) + 20 for _ in range(W)]
    assert all(len(s) == 0 for s in best_track_path(c0, c1, c2, [1] * 3, 1.0, 3.0).supports)
    one = best_track_path(c0, c1, c2, [1] * 3, 1.0, 3.0, k_min=1, k_max=1)
    assert all(len(s) == 1 for s in one.supports)  # ...unless a force is required
    two = best_track_path(c0, c1, c2, [1] * 3, 1.0, 3.0, k_min=2)
    assert all(len(s) == 2 for s in two.supports)
