"""Grids fitted to the time limit and memory (rodforce.solver.search.budget)."""

from __future__ import annotations

import dataclasses

import numpy as np

from rodforce.constraints.bounds import SearchRange
from rodforce.solver.evaluation.runs import problem_from_case
from rodforce.solver.methods.estimate import estimate
from rodforce.solver.search.budget import MAX_SPACING_MM, grid_within_budget, uncuttable_ms

RANGE = SearchRange(0.0, 190.0)


def test_grid_kept_when_it_fits_and_coarsened_just_enough_when_not() -> None:
    grid, note = grid_within_budget(RANGE, 1.0, lambda g: True, 10.0, "because")
    assert note is None and len(grid) == 191
    grid, note = grid_within_budget(RANGE, 0.2, lambda g: len(g) <= 300, 10.0, "because")
    assert len(grid) <= 300 and note.startswith("contacts.grid_spacing_mm: 0.2 mm")
    finer = np.median(np.diff(grid)) / 1.25
    assert len(np.arange(0.0, 190.0 + 1e-9, finer)) > 300  # one step finer would not fit
    grid, note = grid_within_budget(RANGE, 0.2, lambda g: False, 10.0, "because")
    assert np.isclose(np.median(np.diff(grid)), MAX_SPACING_MM)  # never coarser


def test_cost_model_grows_with_the_grid() -> None:
    for method in ("global", "convex"):
        costs = [uncuttable_ms(method, 1064, 2, M, (M - 10) * (M - 9) // 2)
                 for M in (100, 200, 400, 800)]
        assert all(b > 3 * a for a, b in zip(costs, costs[1:], strict=False))


def test_global_coarsens_a_fine_grid_to_its_time_limit(cases) -> None:
    case = cases(3, 1, "three_forces")[0]
    p = problem_from_case(case, case.noisy_points(0.1, np.random.default_rng(0)),
                          method="global")
    p = dataclasses.replace(p, time_limit_ms=200.0,
                            contacts=dataclasses.replace(p.contacts, grid_spacing_mm=0.2))
    res = estimate(p)
    assert any(w.startswith("contacts.grid_spacing_mm: 0.2 mm coarsened") for w in res.warnings)
    assert res.certificate["grid_candidates"] < 951
    assert res.forces  # still an answer, polished off the coarser grid
