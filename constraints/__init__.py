"""Backend-neutral constraint objects.

Each constraint knows its meaning, states itself to every backend (linear
inequalities on stacked force vectors for qpsolvers-style solvers, CVXPY
expressions, a feasibility test on a support) and measures its own violation
on a result, so the response can report the worst violation per constraint.

- (i) point forces: inherent in every method (a candidate grid, or K positions);
- (ii) :class:`MinSpacing`;
- (iii) :class:`FrictionCone` (bowtie in 2D, outside of a cone in 3D);
- (iv) :class:`SlidingDirection`;
- (v) :class:`ForceCount`, :class:`SearchRange`.

:class:`ConstraintSet` bundles them for one problem.
"""

from rodforce.constraints.bounds import SearchRange
from rodforce.constraints.count import ForceCount
from rodforce.constraints.friction import FrictionCone, SlidingDirection
from rodforce.constraints.set import ConstraintSet
from rodforce.constraints.spacing import MinSpacing

__all__ = [
    "ConstraintSet",
    "ForceCount",
    "FrictionCone",
    "MinSpacing",
    "SearchRange",
    "SlidingDirection",
]
