"""The constraint objects: each backend form states the same set, violations measure it."""

from __future__ import annotations

import itertools

import cvxpy as cp
import numpy as np
import pytest

from rodforce.constraints import (
    ConstraintSet,
    ForceCount,
    FrictionCone,
    MinSpacing,
    SearchRange,
    SlidingDirection,
)
from rodforce.solver.problem import Contacts, Friction, Problem


def test_spacing_support_and_violation():
    sp = MinSpacing(10.0)
    assert sp.feasible_support([5.0, 15.0, 40.0])
    assert not sp.feasible_support([5.0, 14.0])
    assert sp.violation([30.0, 5.0, 26.5]) == pytest.approx(6.5)
    assert sp.violation([3.0]) == 0.0
    assert sp.max_count(0.0, 140.0) == 15


@pytest.mark.parametrize("spacing", [0.0, 2.5, 10.0, 33.0])
def test_spacing_windows_state_the_pairwise_rule(spacing):
    """A 0/1 assignment satisfies every window row iff no two active candidates conflict."""
    rng = np.random.default_rng(1)
    s = np.sort(rng.uniform(0, 60, 14))
    sp = MinSpacing(spacing)
    G, h = sp.linear_rows(s)
    C = sp.conflicts(s)
    for _ in range(400):
        z = (rng.random(len(s)) < 0.25).astype(float)
        pairwise_ok = not np.any(C[np.ix_(z > 0, z > 0)])
        rows_ok = bool(np.all(G @ z <= h + 1e-12)) if len(G) else True
        assert pairwise_ok == rows_ok
        assert pairwise_ok == sp.feasible_support(s[z > 0])


def test_spacing_cvxpy_packing_matches_max_count():
    s = np.arange(0.0, 100.5, 1.0)
    sp = MinSpacing(10.0)
    z = cp.Variable(len(s), boolean=True)
    prob = cp.Problem(cp.Maximize(cp.sum(z)), sp.cvxpy(z, s))
    prob.solve(solver="SCIP")
    assert round(prob.value) == sp.max_count(0.0, 100.0) == 11
    assert sp.feasible_support(s[z.value > 0.5])


def test_spacing_position_rows_and_merge():
    sp = MinSpacing(10.0)
    G, h = sp.position_rows(3)
    assert np.all(G @ np.array([0.0, 10.0, 25.0]) <= h + 1e-12)
    assert np.any(G @ np.array([0.0, 9.0, 25.0]) > h)
    merged = sp.merge(np.array([50.0, 20.0, 22.0, 51.0]), np.array([1.0, 3.0, 1.0, 1.0]))
    np.testing.assert_allclose(merged, [20.5, 50.5])


def test_count_rules_and_errors():
    c = ForceCount(1, 3)
    assert list(c.sizes()) == [1, 2, 3]
    assert c.feasible_support([1.0, 2.0])
    assert c.violation([]) == 1 and c.violation([1, 2, 3, 4, 5]) == 2
    G, h = c.linear_rows(5)
    assert np.all(G @ np.array([1, 0, 1, 0, 0.0]) <= h)
    assert np.any(G @ np.zeros(5) > h)
    with pytest.raises(ValueError, match="^contacts.min_forces"):
        ForceCount(3, 2)
    with pytest.raises(ValueError, match="^contacts.max_forces"):
        ForceCount(0, 0)
    with pytest.raises(ValueError, match="^contacts.min_forces"):
        c.check_fits(0)


def test_count_cvxpy():
    z = cp.Variable(6)
    prob = cp.Problem(cp.Minimize(cp.sum(z)), [z >= 0, z <= 1, *ForceCount(2, 3).cvxpy(z)])
    prob.solve(solver="CLARABEL")
    assert prob.value == pytest.approx(2.0, abs=1e-6)


def test_search_range_defaults_and_errors():
    r = SearchRange.for_instrument(None, 200.0)
    assert (r.lo_mm, r.hi_mm) == (0.0, 190.0)
    assert r.violation([-1.0, 191.5]) == pytest.approx(1.5)
    assert r.feasible_support([0.0, 190.0])
    G, h = r.position_rows(2)
    assert np.all(G @ np.array([3.0, 100.0]) <= h)
    with pytest.raises(ValueError, match="^contacts.search_range_mm"):
        SearchRange.for_instrument((0.0, 250.0), 200.0)
    with pytest.raises(ValueError, match="^contacts.search_range_mm"):
        SearchRange(50.0, 20.0)


def test_friction_grid_cvxpy_matches_linear_rows():
    """The DPP grid form and the block rows describe the same cone."""
    rng = np.random.default_rng(3)
    ang = rng.uniform(0, 2 * np.pi, 4)
    T = np.stack([np.cos(ang), np.sin(ang)], 1)
    U = np.stack([-T[:, 1], T[:, 0]], 1) * rng.choice([-1, 1], 4)[:, None]
    fc = FrictionCone(0.3)
    G, h = fc.linear_rows(T, U)
    Fv = cp.Variable((4, 2))
    Tp, Up = cp.Parameter((4, 2)), cp.Parameter((4, 2))
    Tp.value, Up.value = T, U
    cons = fc.cvxpy_rows(Fv, Tp, Up)
    for _ in range(50):
        F = rng.normal(size=(4, 2)) * 10
        Fv.value = F
        ok_cvx = all(np.all(c.violation() <= 1e-9) for c in cons)
        assert ok_cvx == bool(np.all(G @ F.ravel() <= h + 1e-9))
        # The inner cone implies the true (non-convex) friction set.
        if ok_cvx:
            assert fc.feasible(F, T)


def test_sliding_grid_cvxpy():
    T = np.array([[1.0, 0.0], [0.0, 1.0]])
    F = cp.Variable((2, 2))
    prob = cp.Problem(
        cp.Minimize(cp.sum_squares(F - np.array([[-1.0, 2.0], [3.0, -4.0]]))),
        SlidingDirection("inserting").cvxpy_rows(F, T, 1),
    )
    prob.solve(solver="CLARABEL")
    assert SlidingDirection("inserting").violation(F.value, T) < 1e-6
    assert F.value[0, 0] == pytest.approx(0.0, abs=1e-6)


def _problem(**contacts):
    return Problem(
        points_mm=np.zeros((10, 2)),
        stiffness_table=np.array([[0.0, 600.0]]),
        contacts=Contacts(**contacts),
        friction=Friction(0.2, "unknown"),
    )


def test_constraint_set_from_problem():
    cs = ConstraintSet.from_problem(_problem(min_forces=1, max_forces=3), 200.0)
    viol = cs.violations(
        np.array([20.0, 25.0]), np.array([[10.0, 1.0], [0.0, 5.0]]), np.tile([1.0, 0.0], (2, 1))
    )
    assert set(viol) == {"friction", "sliding", "spacing", "count",
                         "search_range"}
    assert viol["spacing"] == pytest.approx(5.0)
    assert viol["friction"] == pytest.approx(10.0 - 0.2 * 1.0)
    assert not cs.feasible_support([20.0, 25.0]) and cs.feasible_support([20.0, 35.0])
    with pytest.raises(ValueError, match="^contacts.min_forces"):
        ConstraintSet.from_problem(
            _problem(min_forces=3, max_forces=3, min_spacing_mm=30.0,
                     search_range_mm=(0.0, 50.0)), 200.0)
    with pytest.raises(ValueError, match="^contacts.search_range_mm"):
        ConstraintSet.from_problem(_problem(search_range_mm=(10.0, 400.0)), 200.0)


def test_exhaustive_feasible_supports_count():
    """feasible_support agrees with brute force over all pairs of a small grid."""
    cs = ConstraintSet.from_problem(_problem(min_spacing_mm=4.0, search_range_mm=(0.0, 9.0)),
                                    20.0)
    s = np.arange(0.0, 10.0)
    n_ok = sum(cs.feasible_support(np.array(p)) for p in itertools.combinations(s, 2))
    assert n_ok == sum(1 for a, b in itertools.combinations(s, 2) if b - a >= 4.0)
