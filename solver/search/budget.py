"""Fit the candidate grid to ``time_limit_ms``.

The search methods stop at their deadline, but two stages cannot be cut: building the
grid's Gram matrix (∝ n·d·(M·d)²) and one vectorized pass over all candidate pairs
(``global``) or the Cholesky factor of the Gram (``convex``, ∝ (M·d)³). On fine grids
they alone overran the limit several times (``global``, 0.2 mm grid, 200 ms limit:
801 ms; ``convex``, 0.1 mm, 500 ms: 8.2 s). So when their predicted time exceeds a
share of the limit, the grid is coarsened in steps of 1.25× (never beyond
:data:`MAX_SPACING_MM` or half the minimum spacing): the positions are polished off the
grid afterwards, so a coarser grid costs little accuracy, and the result says so.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rodforce.constraints.bounds import SearchRange
from rodforce.solver.model.grid import candidate_grid

MAX_SPACING_MM = 2.0
"""Coarsest grid the budget may choose (mm)."""

SHARE = 0.5
"""Share of the time limit the uncuttable stages may take."""

MAX_TRIPLES = 10_000_000
"""Most three-force supports ``global`` enumerates (their bounds take ~32 bytes each:
0.32 GB); a finer grid is coarsened whatever the time limit."""

# Unit costs (ms) measured on one core of the 2-core CI machine (benchmarks/speed_*.py
# and the M-sweep in the commit that added this module), rounded up.
MS_PER_GRAM_ENTRY = 4.5e-8  # per n·d·(M·d)²
# global's pair bound passes (1 for pairs, 1 begun for triples): compiled
# (solver/search/schur_jit.py), 16 652 pairs of a 192-candidate 2D grid in 1.8-2.1 ms
# on a loaded machine; 1e-3 when they were numpy passes.
MS_PER_PAIR = 2.0e-4
MS_PER_FACTOR_FLOP = 2.5e-7  # convex's Cholesky and solves, per (M·d)³ / 3


def uncuttable_ms(method: str, n_rows: int, d: int, M: int, n_pairs: int = 0) -> float:
    """Predicted time (ms) of the stages a deadline cannot interrupt.

    Parameters
    ----------
    method : "global" or "convex"
    n_rows : number of data rows n·d
    d : dimension
    M : number of candidates
    n_pairs : spacing-feasible candidate pairs (``global``'s pair pass; unused by convex)
    """
    md = M * d
    ms = MS_PER_GRAM_ENTRY * n_rows * md * md
    if method == "global":
        ms += MS_PER_PAIR * n_pairs
    else:
        ms += MS_PER_FACTOR_FLOP * md**3 / 3
    return ms


def grid_within_budget(
    search_range: SearchRange,
    spacing_mm: float,
    fits: Callable[[np.ndarray], bool],
    min_spacing_mm: float,
    why: str,
) -> tuple[np.ndarray, str | None]:
    """The requested grid, or the finest coarser one that ``fits``.

    Returns the grid (M,) mm and a warning naming ``why`` (None when the grid was kept).
    """
    grid = candidate_grid(search_range, spacing_mm)
    if fits(grid):
        return grid, None
    top = max(spacing_mm, min(MAX_SPACING_MM, 0.5 * min_spacing_mm))
    spacing = spacing_mm
    while spacing < top and not fits(grid):
        spacing = min(1.25 * spacing, top)
        grid = candidate_grid(search_range, spacing)
    if spacing == spacing_mm:
        return grid, None
    return grid, (
        f"contacts.grid_spacing_mm: {spacing_mm:g} mm coarsened to {spacing:.3g} mm "
        f"({len(grid)} candidates) {why}; positions are still polished off the grid"
    )
