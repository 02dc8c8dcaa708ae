"""What the data say about the input itself: which end is the tip, and plausibility.

:func:`orient` puts the points tip first (``centerline.order``: given, or ``auto``),
:func:`input_notes` and :func:`output_notes` are the warnings for input that may still
be right (pixels sent as mm, dropped duplicates, an unused solver, forces no instrument
bears). Each warning names the field to check.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from rodforce.solver.methods.common import METHODS, build_model, point_noise_mm
from rodforce.solver.model.orientation import DECISIVE_CHI2, end_curvature_chi2
from rodforce.solver.model.rod import RodModel
from rodforce.solver.problem import Problem, Result

ORDER_RMS_RATIO = 1.5
"""With known positions both orientations are fitted; one whose RMS residual is this many
times the other's is wrong (measured: the wrong one was 2.3–11× worse on 20 of 20
simulated frames of all five families)."""


UNDECIDED_ORDER = ("centerline.order: the shape does not show which end is the free tip, so "
                   "the first point was taken as the tip; set centerline.order to "
                   "'tip_to_base' or 'base_to_tip' to be sure")


def _reversed(problem: Problem) -> Problem:
    return replace(problem, points_mm=np.ascontiguousarray(problem.points_mm[::-1]))


def _no_check(result: Result) -> list[str]:
    return []


@dataclass
class Oriented:
    """What :func:`orient` decided.

    Attributes
    ----------
    problem : Problem
        Tip-first points, ``order="tip_to_base"``.
    model : RodModel
        Its model (built once, shared by every attempt).
    point_order : str
        The order the input points were taken in; ``source``: ``"request"`` or ``"data"``.
    notes : list of str
        Warnings known before the solve; ``check(result)`` gives those known after it.
    known : Result or None
        The ``known`` fit of ``problem`` on ``model`` when deciding needed it (the solve
        then reuses it instead of fitting again).
    """

    problem: Problem
    model: RodModel
    point_order: str
    source: str
    notes: list[str] = field(default_factory=list)
    check: Callable[[Result], list[str]] = _no_check
    known: Result | None = None


def orient(problem: Problem) -> Oriented:
    """Put the points tip first, as ``problem.order`` says or, for ``auto``, as the data
    say; warn when an explicit order looks wrong.

    Known positions: both orientations are fitted (``known``) and the RMS residuals
    compared (:data:`ORDER_RMS_RATIO`). Unknown positions: both orientations fit about
    equally well, so only the end-curvature test
    (:func:`rodforce.solver.model.orientation.end_curvature_chi2`) can tell, and often it
    cannot; then the first point is taken as the tip and a warning says so.

    An explicit order with known positions is compared with the other orientation after
    the solve (:attr:`Oriented.check`), so that it costs one extra fit, not two; ``auto``
    fits both and hands the chosen one's fit on (:attr:`Oriented.known`).
    """
    asked = problem.order
    taken = "base_to_tip" if asked == "base_to_tip" else "tip_to_base"
    given = replace(_reversed(problem) if taken == "base_to_tip" else problem,
                    order="tip_to_base")
    model = build_model(given)
    other_name = "base_to_tip" if taken == "tip_to_base" else "tip_to_base"
    flip = False
    note = None
    other_model = None
    fits: dict[str, Result] = {}
    uses_positions = given.method in ("known", "auto") and bool(given.contacts.known_positions_mm)
    if uses_positions and "known" in METHODS:
        other = _reversed(given)
        other_model = build_model(other)
        fits[other_name] = METHODS["known"](other, other_model)
        rms_other = fits[other_name].rms_residual_mm

        def worse(rms_this: float) -> str | None:
            if rms_this > ORDER_RMS_RATIO * rms_other:
                return (f"the known positions fit {rms_this / rms_other:.1f} times better "
                        f"with the points read {other_name.replace('_', ' ')}")
            return None

        if asked != "auto":
            def check(result: Result) -> list[str]:
                why = worse(result.rms_residual_mm)
                return [] if why is None else [
                    f"centerline.order: the points are read {taken.replace('_', ' ')} as "
                    f"requested, but {why}: check which end is the tip"]

            return Oriented(given, model, taken, "request", check=check)
        fits[taken] = METHODS["known"](given, model)
        note = worse(fits[taken].rms_residual_mm)
        flip = note is not None
    elif given.rest_points_mm is None:  # a pre-shaped tip is curved at rest
        chi_first, chi_last = end_curvature_chi2(model.cl.raw_mm, model.cl.s_mm,
                                                 point_noise_mm(model))
        if chi_first - chi_last >= DECISIVE_CHI2:
            flip = asked == "auto"
            note = ("the curvature vanishes at the last point, not the first, as it does at "
                    "a free tip")
        elif asked == "auto" and abs(chi_first - chi_last) < DECISIVE_CHI2:
            return Oriented(given, model, taken, "data", [UNDECIDED_ORDER])
    elif asked == "auto":
        return Oriented(given, model, taken, "data", [UNDECIDED_ORDER])
    if asked == "auto":
        if not flip:
            return Oriented(given, model, taken, "data", known=fits.get(taken))
        flipped = _reversed(given)
        return Oriented(flipped, other_model or build_model(flipped), other_name, "data", [
            f"centerline.order: the points were read {other_name.replace('_', ' ')} (last "
            f"point the tip): {note}; set centerline.order to say which end is the tip"
        ], known=fits.get(other_name))
    if note:
        return Oriented(given, model, taken, "request", [
            f"centerline.order: the points are read {taken.replace('_', ' ')} as requested, "
            f"but {note}: check which end is the tip"])
    return Oriented(given, model, taken, "request")


# -- plausibility --------------------------------------------------------------------
FIELD_OF_VIEW_MM = 500.0
"""Longer than this, a centerline is not from one fluoroscopy image (detectors are
≤ 43 cm across): pixels sent as mm, most likely."""
MAX_PLAUSIBLE_FORCE_MN = 2000.0
"""A contact force above 2 N on a guidewire or catheter: a wrong stiffness or unit."""


def input_notes(problem: Problem, model: RodModel) -> list[str]:
    """Warnings about input that may still be right (each names the field to check)."""
    notes = []
    dropped = len(problem.points_mm) - len(model.cl.raw_mm)
    if dropped:
        notes.append(f"centerline.points: {dropped} point(s) repeating the one before were "
                     "dropped")
    length = model.cl.length_mm
    if length > FIELD_OF_VIEW_MM:
        notes.append(f"centerline.units: the centerline is {length:.0f} mm long, longer than "
                     "a fluoroscopy image shows; if the coordinates are pixels, set "
                     "units 'px' and pixel_spacing_mm")
    pts = np.asarray(problem.points_mm, dtype=float)
    if np.all(pts == np.round(pts)) and np.median(np.linalg.norm(np.diff(pts, axis=0),
                                                                 axis=1)) <= 1.5:
        notes.append("centerline.units: every coordinate is a whole number about 1 apart, as "
                     "pixel coordinates are; if they are pixels, set units 'px' and "
                     "pixel_spacing_mm")
    known = problem.method == "known" or (problem.method == "auto"
                                          and bool(problem.contacts.known_positions_mm))
    if problem.solver and known:
        notes.append(f"solver: {problem.solver!r} is not used with known positions (their "
                     "small QPs are solved by DAQP, Clarabel as fallback)")
    return notes


def output_notes(result: Result) -> list[str]:
    """Warnings about the answer itself."""
    big = [f.magnitude_mN for f in result.forces if f.magnitude_mN > MAX_PLAUSIBLE_FORCE_MN]
    if big:
        return [f"forces: {max(big):.0f} mN is more than a guidewire or catheter can bear "
                "without kinking; check instrument.bending_stiffness_Nmm2 and "
                "centerline.units"]
    return []
