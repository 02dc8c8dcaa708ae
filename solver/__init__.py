"""rodforce solver: the linearized Cosserat rod model, estimation methods and the simulator.

Layers, each importing only those below it::

    evaluation   (tests and benchmarks only)
    methods      known, paper, convex, global; the fallback chain
    search       branch and bound, bounds, relaxation, polish, MIQP
    fit          constrained fits on a support, small QPs, Gauss–Newton
    uncertainty  95 % intervals
    model        preprocessing, the rod model, grids, the count rule
    problem      plain inputs and outputs

``simulate`` stands apart and imports none of them. The entry point is
:func:`rodforce.solver.methods.estimate.estimate` (``Problem -> Result``).
Nothing in this package knows about HTTP.
"""
