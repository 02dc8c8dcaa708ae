"""The contact search range (constraint v).

:class:`SearchRange` is the interval ``[lo, hi]`` (mm from the tip) where contacts
are sought. Default: the tip to 10 mm short of the proximal end (the last few
millimetres carry almost no bending moment, so a force there is unobservable).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rodforce.errors import InputError

DEFAULT_BASE_MARGIN_MM = 10.0


@dataclass(frozen=True)
class SearchRange:
    """Contacts are sought at ``lo_mm ≤ s ≤ hi_mm`` (mm from the tip)."""

    lo_mm: float
    hi_mm: float
    name: str = "search_range"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lo_mm) and np.isfinite(self.hi_mm)):
            raise InputError("contacts.search_range_mm", "bounds must be finite")
        if not 0 <= self.lo_mm < self.hi_mm:
            raise InputError(
                "contacts.search_range_mm", "must be [s_min, s_max] with 0 <= s_min < s_max, "
                f"got [{self.lo_mm}, {self.hi_mm}]"
            )

    @classmethod
    def for_instrument(
        cls, search_range_mm: tuple[float, float] | None, length_mm: float
    ) -> SearchRange:
        """The requested range checked against the instrument length, or the default.

        Raises
        ------
        ValueError
            ``contacts.search_range_mm`` when the range reaches beyond the instrument.
        """
        if search_range_mm is None:
            hi = length_mm - DEFAULT_BASE_MARGIN_MM
            if hi <= 0:
                hi = length_mm
            return cls(0.0, float(hi))
        if len(search_range_mm) != 2:
            raise InputError("contacts.search_range_mm", "must be [s_min, s_max]")
        lo, hi = (float(v) for v in search_range_mm)
        # Arclength of the smoothed curve differs from the nominal length by a
        # fraction of a millimetre; tolerate that much.
        if hi > length_mm + 0.5:
            raise InputError(
                "contacts.search_range_mm", f"s_max {hi:.1f} mm lies beyond the instrument "
                f"(length {length_mm:.1f} mm from the tip)"
            )
        return cls(lo, min(hi, float(length_mm)))

    @property
    def width_mm(self) -> float:
        return self.hi_mm - self.lo_mm

    def clip(self, s_mm: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(s_mm, dtype=float), self.lo_mm, self.hi_mm)

    def violation(self, s_mm: np.ndarray) -> float:
        """Largest distance (mm) of a contact ``s_mm`` (K,) outside the range; 0 inside."""
        s = np.atleast_1d(np.asarray(s_mm, dtype=float))
        if s.size == 0:
            return 0.0
        return float(max(0.0, self.lo_mm - s.min(), s.max() - self.hi_mm))

    def feasible_support(self, s_mm: np.ndarray, tol_mm: float = 1e-9) -> bool:
        return self.violation(s_mm) <= tol_mm

    def position_rows(self, K: int) -> tuple[np.ndarray, np.ndarray]:
        """``G s ≤ h`` (2K rows) for continuous positions s (K,) mm."""
        eye = np.eye(K)
        return np.vstack([eye, -eye]), np.concatenate(
            [np.full(K, self.hi_mm), np.full(K, -self.lo_mm)]
        )

    def cvxpy(self, s) -> list:
        """``lo ≤ s ≤ hi`` on a CVXPY variable of continuous positions."""
        return [s >= self.lo_mm, s <= self.hi_mm]
