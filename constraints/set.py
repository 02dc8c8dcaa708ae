"""All constraints of one problem, bundled.

:class:`ConstraintSet` is what a method asks for: built once per problem from the
request (:meth:`ConstraintSet.from_problem`), it validates that the limits agree with
each other and with the instrument, tests a support, reports the worst violation
of every constraint on a result, and gives a hashable key of its *structure* (what
changes the shape of a compiled optimization problem, not the per-frame data).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rodforce.constraints.bounds import SearchRange
from rodforce.constraints.count import ForceCount
from rodforce.constraints.friction import FrictionCone, SlidingDirection
from rodforce.constraints.spacing import MinSpacing
from rodforce.errors import InputError


@dataclass(frozen=True)
class ConstraintSet:
    """Friction (iii), sliding (iv), spacing (ii), count and range (v)."""

    friction: FrictionCone
    sliding: SlidingDirection
    spacing: MinSpacing
    count: ForceCount
    search_range: SearchRange

    def __post_init__(self) -> None:
        fits = self.spacing.max_count(self.search_range.lo_mm, self.search_range.hi_mm)
        self.count.check_fits(fits)

    @classmethod
    def from_problem(cls, problem, length_mm: float) -> ConstraintSet:
        """Constraints of a :class:`rodforce.solver.problem.Problem` on an instrument of
        ``length_mm``.

        Raises
        ------
        ValueError
            Naming the field (``contacts.…``, ``friction.…``) for contradictory limits.
        """
        c, f = problem.contacts, problem.friction
        mu = f.coefficient
        if mu is not None and not (np.isfinite(mu) and mu >= 0):
            raise InputError("friction.coefficient", f"must be >= 0, got {mu}")
        if f.sliding not in ("unknown", "inserting", "retracting", "none"):
            raise InputError("friction.sliding", f"unknown value {f.sliding!r}")
        return cls(
            friction=FrictionCone(mu),
            sliding=SlidingDirection(f.sliding),
            spacing=MinSpacing(float(c.min_spacing_mm)),
            count=ForceCount(int(c.min_forces), int(c.max_forces)),
            search_range=SearchRange.for_instrument(c.search_range_mm, length_mm),
        )

    def structure_key(self) -> tuple:
        """What shapes a compiled problem: friction on/off and μ, sliding rule."""
        return (self.friction.mu, self.sliding.sliding)

    def feasible_support(self, s_mm: np.ndarray) -> bool:
        """Spacing, count and range on a support (forces are checked by :meth:`violations`)."""
        return (
            self.spacing.feasible_support(s_mm)
            and self.count.feasible_support(s_mm)
            and self.search_range.feasible_support(s_mm)
        )

    def violations(
        self, s_mm: np.ndarray, forces: np.ndarray, tangents: np.ndarray
    ) -> dict[str, float]:
        """Worst violation per constraint name: mm for positions, mN for forces, a count.

        Parameters
        ----------
        s_mm : (K,) mm; forces : (K, d) mN; tangents : (K, d) unit tangents at the contacts.
        """
        K = len(np.atleast_1d(s_mm))
        forces = np.asarray(forces, dtype=float)
        d = forces.shape[-1] if forces.ndim > 1 else max(forces.size // max(K, 1), 1)
        forces = forces.reshape(K, d)
        tangents = np.asarray(tangents, dtype=float).reshape(forces.shape)
        return {
            self.friction.name: self.friction.violation(forces, tangents),
            self.sliding.name: self.sliding.violation(forces, tangents),
            self.spacing.name: self.spacing.violation(s_mm),
            self.count.name: self.count.violation(s_mm),
            self.search_range.name: self.search_range.violation(s_mm),
        }
