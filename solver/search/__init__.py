"""Searching unknown contact positions on a candidate grid.

- :mod:`.branch_bound` — the exact search over supports of one size (``global``);
- :mod:`.bounds` — its lower bounds; :mod:`.multipliers` — per-force Lagrange multipliers;
- :mod:`.relaxation`, :mod:`.relaxed_supports` — the group-sparse convex relaxation and
  the supports it yields (``convex``);
- :mod:`.polish` — moving a grid support off the grid;
- :mod:`.miqp` — the mixed-integer formulation solved by SCIP;
- :mod:`.budget` — fitting the grid to the time limit.
"""
