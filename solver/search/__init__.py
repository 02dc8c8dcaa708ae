"""Searching unknown contact positions on a candidate grid.

- :mod:`.branch_bound` — the exact search over supports of one size (``global``);
- :mod:`.bounds` — its lower bounds; :mod:`.multipliers` — per-force Lagrange multipliers;
  :mod:`.schur_jit`, :mod:`.dual_jit` and ``fit.faces_jit`` — their compiled kernels
  (numba; :func:`warm_up`);
- :mod:`.relaxation`, :mod:`.relaxed_supports` — the group-sparse convex relaxation and
  the supports it yields (``convex``);
- :mod:`.polish` — moving a grid support off the grid;
- :mod:`.miqp` — the mixed-integer formulation solved by SCIP;
- :mod:`.budget` — fitting the grid to the time limit.
"""


def warm_up() -> None:
    """Compile, or load from numba's cache, every kernel (the exact search's, the rod
    design's, the fits' normal directions), so that no request pays for it (~1.5 s from
    the cache; ~30–60 s the first time on a machine)."""
    import numpy as np

    from rodforce.solver import jit
    from rodforce.solver.fit import normals_jit
    from rodforce.solver.fit.batch_qp import COMPILED_FROM, solve_faces
    from rodforce.solver.model import rod_jit
    from rodforce.solver.search import dual_jit, schur_jit

    if not jit.CACHED:  # nowhere to cache them: the numpy paths serve (rodforce.solver.jit)
        return
    schur_jit.warm_up()
    dual_jit.warm_up()
    rod_jit.warm_up()
    normals_jit.warm_up()
    B = COMPILED_FROM  # a batch that takes the compiled face enumeration
    solve_faces(np.eye(4)[None].repeat(B, 0), np.ones((B, 4)), 2, 2, 0.3, [1, -1], False)
