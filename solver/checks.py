"""Numeric checks of a frame's inputs, shared by the library and the HTTP schemas.

Every check raises :class:`rodforce.errors.InputError` naming the request field, so a
library caller of :func:`rodforce.estimate` gets the same messages as an HTTP client
(whose schemas call these same functions). Units: mm, N·mm².
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rodforce.errors import InputError

COORD_LIMIT_MM = 1e6
"""Largest coordinate accepted (mm); beyond it the least squares overflows."""
MIN_LENGTH_MM = 1.0
"""Shortest centerline accepted (polyline length, mm): below it, a unit mix-up."""
EI_RANGE_NMM2 = (1e-3, 1e7)
"""EI of real instruments is 1–5000 N·mm²; far outside, the linear algebra degenerates."""
MAX_KNOWN_CONTACTS = 6
"""The 2D bowtie enumerates 2^K contact sides per linearization: K stays small."""
MIN_POINTS = 8


def check_points_mm(points_mm: np.ndarray, field: str, min_points: int = MIN_POINTS) -> None:
    """A centerline (n, d) in mm: d in {2, 3}, finite, bounded, enough distinct points,
    at least :data:`MIN_LENGTH_MM` long."""
    p = np.asarray(points_mm, dtype=float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise InputError(field, "every point must have 2 or 3 coordinates, all the same")
    if len(p) < min_points:
        raise InputError(field, f"need at least {min_points} points, got {len(p)}")
    if not np.all(np.isfinite(p)):
        raise InputError(field, "coordinates must be finite numbers")
    if not np.all(np.abs(p) <= COORD_LIMIT_MM):
        raise InputError(field, f"coordinates must lie within ±{COORD_LIMIT_MM:g} mm "
                                f"(largest {float(np.abs(p).max()):.3g} mm)")
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    if np.count_nonzero(seg > 0) < min_points - 1:
        raise InputError(field, f"need at least {min_points} distinct points")
    length = float(seg.sum())
    if length < MIN_LENGTH_MM:
        raise InputError(field, f"the centerline is only {length:.3g} mm long (at least "
                                f"{MIN_LENGTH_MM:g} mm); are the coordinates in mm?")


def check_length(points_mm: np.ndarray, instrument_length_mm: float | None) -> None:
    """A centerline cannot be longer than its instrument (2 % and 1 mm of slack for the
    noise's stretch of a polyline)."""
    if instrument_length_mm is None:
        return
    if not (np.isfinite(instrument_length_mm) and instrument_length_mm > 0):
        raise InputError("instrument.length_mm", f"must be > 0, got {instrument_length_mm}")
    length = float(np.linalg.norm(np.diff(np.asarray(points_mm, float), axis=0), axis=1).sum())
    if length > 1.02 * instrument_length_mm + 1.0:
        raise InputError("centerline.points", f"the centerline is {length:.0f} mm long, longer "
                         f"than the instrument (instrument.length_mm {instrument_length_mm:g}); "
                         "if the coordinates are pixels, set centerline.units 'px' and "
                         "pixel_spacing_mm")


def check_stiffness(value: float | Sequence[Sequence[float]] | np.ndarray,
                    field: str = "instrument.bending_stiffness_Nmm2") -> None:
    """EI (N·mm²): a positive number, or a table of rows ``[s_mm, EI_Nmm2]`` with
    ``s_mm`` strictly increasing from ``>= 0``, every EI in :data:`EI_RANGE_NMM2`."""
    lo, hi = EI_RANGE_NMM2
    if np.ndim(value) == 2 and np.shape(value) == (1, 2) and float(value[0][0]) == 0.0:
        value = value[0][1]  # a constant EI as a one-row table: the same messages
    if np.ndim(value) == 0:
        v = float(value)
        if not v > 0:
            raise InputError(field, "must be > 0")
        if not lo <= v <= hi:
            raise InputError(field, f"must be between {lo:g} and {hi:g} N·mm²")
        return
    rows = list(value)
    if len(rows) == 0:
        raise InputError(field, "the table is empty")
    if any(np.ndim(r) != 1 or len(r) != 2 for r in rows):
        raise InputError(field, "each row must be [s_mm, EI_Nmm2]")
    t = np.asarray(rows, dtype=float)
    if not np.all(np.isfinite(t)):
        raise InputError(field, "every entry must be a finite number")
    if np.any(np.diff(t[:, 0]) <= 0):
        raise InputError(field, "s_mm must be strictly increasing")
    if np.any(t[:, 1] <= 0):
        raise InputError(field, "every EI must be > 0")
    if np.any((t[:, 1] < lo) | (t[:, 1] > hi)):
        raise InputError(field, f"every EI must be between {lo:g} and {hi:g} N·mm²")
    if t[0, 0] < 0:
        raise InputError(field, "s_mm must be >= 0 (measured from the tip)")


def check_anchor(mode: str, position_mm, tangent, dim: int) -> None:
    """A known anchor has a position and a non-zero tangent of the points' dimension."""
    if mode not in ("free", "known"):
        raise InputError("anchor.mode", f"must be 'free' or 'known', got {mode!r}")
    if mode != "known":
        return
    if position_mm is None or tangent is None:
        raise InputError("anchor", "mode 'known' needs position_mm and tangent")
    if len(position_mm) != dim or len(tangent) != dim:
        raise InputError("anchor", f"position_mm and tangent need {dim} coordinates")
    if not (np.all(np.isfinite(position_mm)) and np.all(np.isfinite(tangent))):
        raise InputError("anchor", "position_mm and tangent must be finite numbers")
    if float(np.linalg.norm(tangent)) == 0:
        raise InputError("anchor.tangent", "must not be zero")


def check_solver(name: str | None) -> None:
    """``solver`` must name an installed CVXPY solver (``cvxpy:`` prefix allowed) or
    ``scip``; checked whatever the method, so a typo is never silently ignored."""
    if name is None:
        return
    import cvxpy as cp

    installed = sorted(s.lower() for s in cp.installed_solvers())
    key = str(name).strip().lower().removeprefix("cvxpy:")
    if key not in installed and key != "scip":
        raise InputError("solver", f"unknown solver {name!r}; installed: "
                                   f"{', '.join(installed)}")


def check_contacts(known_positions_mm, min_forces: int, max_forces: int,
                   min_spacing_mm: float, search_range_mm, grid_spacing_mm: float) -> None:
    """Counts, positions, spacing and range of the contacts (mm)."""
    if not 1 <= max_forces <= 3:
        raise InputError("contacts.max_forces", f"must be 1 to 3, got {max_forces}")
    if not 0 <= min_forces <= 3:
        raise InputError("contacts.min_forces", f"must be 0 to 3, got {min_forces}")
    if min_forces > max_forces:
        raise InputError("contacts.min_forces",
                         f"{min_forces} exceeds contacts.max_forces {max_forces}")
    if not (np.isfinite(min_spacing_mm) and min_spacing_mm >= 0):
        raise InputError("contacts.min_spacing_mm", f"must be >= 0, got {min_spacing_mm}")
    if not (np.isfinite(grid_spacing_mm) and grid_spacing_mm > 0):
        raise InputError("contacts.grid_spacing_mm", f"must be > 0, got {grid_spacing_mm}")
    if known_positions_mm is not None:
        pos = np.asarray(known_positions_mm, dtype=float)
        if len(pos) == 0:
            raise InputError("contacts.known_positions_mm", "give at least one position")
        if len(pos) > MAX_KNOWN_CONTACTS:
            raise InputError("contacts.known_positions_mm",
                             f"at most {MAX_KNOWN_CONTACTS} positions, got {len(pos)}")
        if not np.all(np.isfinite(pos)) or np.any(pos < 0):
            raise InputError("contacts.known_positions_mm", "positions must be >= 0")
        if len(np.unique(pos)) != len(pos):
            raise InputError("contacts.known_positions_mm", "positions must be distinct")
    if search_range_mm is not None:
        r = list(search_range_mm)
        if len(r) != 2 or not (np.all(np.isfinite(r)) and 0 <= r[0] < r[1]):
            raise InputError("contacts.search_range_mm",
                             "must be [s_min, s_max] with 0 <= s_min < s_max")
