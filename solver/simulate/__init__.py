"""The independent nonlinear forward simulator (Kirchhoff rod, Chebyshev collocation).

It shares no code with the linear model (:mod:`rodforce.solver.model`); tests and
benchmarks validate every method against it.

- :mod:`.rod` — the public API: :class:`Rod`, :class:`PointLoad`, :func:`simulate`;
- :mod:`.system` — the collocated equations; :mod:`.core` — grid and Newton solver;
- :mod:`.spec` — checking the JSON spec of ``rodforce simulate``.
"""

from rodforce.solver.simulate.rod import PointLoad, Rod, Simulation, simulate, simulate_from_dict

__all__ = ["PointLoad", "Rod", "Simulation", "simulate", "simulate_from_dict"]
