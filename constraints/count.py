"""Minimum and maximum number of forces (constraint v).

Backends:
- a support: :meth:`ForceCount.feasible_support` (``k_min ≤ K ≤ k_max``), and
  :meth:`ForceCount.sizes` for the supports an exact search has to enumerate;
- binaries ``z`` (M,) on a candidate grid: ``k_min ≤ Σ z ≤ k_max``
  (:meth:`ForceCount.linear_rows`, :meth:`ForceCount.cvxpy`).

A continuous relaxation (the convex method) cannot state a count; there it is met
by pruning the relaxed solution to at most ``k_max`` clusters and padding to
``k_min`` (see ``solver/convex.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rodforce.errors import InputError


@dataclass(frozen=True)
class ForceCount:
    """``k_min ≤ number of forces ≤ k_max``.

    Raises
    ------
    ValueError
        ``contacts.min_forces`` / ``contacts.max_forces`` when the counts contradict
        each other or are negative.
    """

    k_min: int = 1
    k_max: int = 2
    name: str = "count"

    def __post_init__(self) -> None:
        if self.k_min < 0:
            raise InputError("contacts.min_forces", f"must be >= 0, got {self.k_min}")
        if self.k_max < 1:
            raise InputError("contacts.max_forces", f"must be >= 1, got {self.k_max}")
        if self.k_min > self.k_max:
            raise InputError(
                "contacts.min_forces", f"{self.k_min} exceeds contacts.max_forces {self.k_max}"
            )

    def sizes(self) -> range:
        """Support sizes to consider, ``k_min..k_max`` (0 included when allowed)."""
        return range(self.k_min, self.k_max + 1)

    def violation(self, s_mm: np.ndarray) -> float:
        """Number of forces by which a support (K,) is outside ``[k_min, k_max]``."""
        K = len(np.atleast_1d(s_mm))
        return float(max(0, self.k_min - K, K - self.k_max))

    def feasible_support(self, s_mm: np.ndarray) -> bool:
        return self.violation(s_mm) == 0

    def check_fits(self, max_count: int, field: str = "contacts.min_forces") -> None:
        """Raise when ``k_min`` contacts cannot fit (``max_count`` from spacing and range)."""
        if self.k_min > max_count:
            raise InputError(
                field, f"{self.k_min} forces cannot fit in the search range at the "
                f"minimum spacing (at most {max_count})")

    def linear_rows(self, M: int) -> tuple[np.ndarray, np.ndarray]:
        """``G z ≤ h`` (2 rows) on M candidate binaries or their relaxation."""
        ones = np.ones((1, M))
        return np.vstack([ones, -ones]), np.array([float(self.k_max), -float(self.k_min)])

    def cvxpy(self, z) -> list:
        """CVXPY constraints on a (M,) variable ``z``."""
        import cvxpy as cp

        total = cp.sum(z)
        out = [total <= self.k_max]
        if self.k_min > 0:
            out.append(total >= self.k_min)
        return out
