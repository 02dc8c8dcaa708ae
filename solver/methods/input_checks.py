"""What the data say about the input itself: which end is the tip, and plausibility.

:func:`orient` puts the points tip first (``centerline.order``: given, or ``auto``),
:func:`input_notes` and :func:`output_notes` are the warnings for input that may still
be right (pixels sent as mm, coordinates in the wrong unit seen from their noise and
bends, dropped duplicates, an unused solver, forces no instrument bears). Each warning
names the field to check.

The warnings speak of the points in mm, as the library takes them: what a caller can do
about pixels is said in the solver's terms (:data:`PIXELS_TO_MM`,
:data:`CHECK_STIFFNESS_AND_UNITS`). The HTTP layer puts its request fields in their place
(``centerline.units 'px'`` and ``pixel_spacing_mm``, see
:func:`rodforce.app.messages.in_request_terms`), so the service and the CLI keep their
words while a library caller is not told to set fields it does not have.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from rodforce.solver.methods.common import METHODS, build_model, point_noise_mm
from rodforce.solver.methods.known import estimate_known
from rodforce.solver.model.count_rule import SIGMA_FLOOR_MM
from rodforce.solver.model.orientation import DECISIVE_CHI2, end_curvature_chi2
from rodforce.solver.model.preprocess import Centerline, arclength, smooth
from rodforce.solver.model.rod import RodModel
from rodforce.solver.problem import Problem, Result, Smoothing

ORDER_CHECK_ITERATIONS = 3
"""Re-linearizations of the other orientation's fit (:func:`orient`): its residual only
decides whether it fits :data:`ORDER_RMS_RATIO` times better."""
ORDER_RMS_RATIO = 1.5
"""With known positions both orientations are fitted; one whose RMS residual is this many
times the other's is wrong (measured: the wrong one was 2.3–11× worse on 20 of 20
simulated frames of all five families)."""
AT_NOISE_SHARE = 0.8
"""No orientation fits with an RMS residual below this share of √d × the points' own
model-free noise (``fit.point_noise_mm``; a least-squares residual keeps all but the
fitted parameters' share of the noise, and the model-free estimate errs by a few %): a
given order within :data:`ORDER_RMS_RATIO` of it is not checked against the other one."""


PIXELS_TO_MM = "multiply them by the pixel spacing (mm)"
"""What to do with pixel coordinates, after "if the coordinates are pixels, "."""
CHECK_STIFFNESS_AND_UNITS = ("check instrument.bending_stiffness_Nmm2 and that the coordinates "
                             "are in mm")
"""What to check when a force is more than an instrument bears."""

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
    fits both, the other orientation without intervals (only its residual is compared),
    and hands the given orientation's fit on when it is kept (:attr:`Oriented.known`).
    """
    asked = problem.order
    taken = "base_to_tip" if asked == "base_to_tip" else "tip_to_base"
    given = replace(_reversed(problem) if taken == "base_to_tip" else problem,
                    order="tip_to_base")
    model = build_model(given)
    other_name = "base_to_tip" if taken == "tip_to_base" else "tip_to_base"
    flip = False
    note = None
    fits: dict[str, Result] = {}
    uses_positions = given.method in ("known", "auto") and bool(given.contacts.known_positions_mm)
    if uses_positions and "known" in METHODS:
        other = _reversed(given)
        fitted_other: list[float] = []
        # No fit is much below the noise: a given order that fits within ORDER_RMS_RATIO
        # of this floor cannot be ORDER_RMS_RATIO times worse than the other one, so the
        # other is fitted only when the given one fits worse than that.
        floor = AT_NOISE_SHARE * np.sqrt(model.dim) * point_noise_mm(model)

        def rms_other() -> float:
            if not fitted_other:
                # Only its residual is compared: no intervals (the chosen fit has them),
                # and ORDER_CHECK_ITERATIONS re-linearizations (measured: the RMS ratio
                # of the two orientations after 2 is within 3 % of the converged one on
                # 18 frames, where the wrong orientation fitted 2.8–13.5× worse).
                rough = replace(other, relinearize_iterations=min(
                    ORDER_CHECK_ITERATIONS, other.relinearize_iterations))
                fitted_other.append(estimate_known(rough, build_model(other),
                                                   intervals=False).rms_residual_mm)
            return fitted_other[0]

        def worse(rms_this: float) -> str | None:
            if rms_this <= ORDER_RMS_RATIO * floor:
                return None
            if rms_this > ORDER_RMS_RATIO * rms_other():
                return (f"the known positions fit {rms_this / rms_other():.1f} times better "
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
        return Oriented(flipped, build_model(flipped), other_name, "data", [
            f"centerline.order: the points were read {other_name.replace('_', ' ')} (last "
            f"point the tip): {note}; set centerline.order to say which end is the tip"
        ])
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
MAX_PLAUSIBLE_NOISE_MM = 1.0
"""More model-free noise per coordinate (``fit.point_noise_mm``) than this is not from a
fluoroscopy image in mm: detector pixels are 0.1–0.5 mm and segmentation errs by about a
pixel, so σ ≤ 0.5 mm; above 1 mm the coordinates are more likely pixels of a magnified
image or in 0.1 mm (0.1 mm of noise reads 1 there, 0.25 mm 2.5). On 300 simulated frames
(five families, 20 each at 0, 0.1 and 0.25 mm noise) it read at most 0.29 mm, at 0.5 mm
noise at most 0.56 mm; 4th differences see the curve itself only at spacings far beyond
a segmentation's (0.003 mm on noise-free frames 7.5 mm apart)."""
MIN_PLAUSIBLE_BEND_RADIUS_MM = 1.0
"""A guidewire or catheter bent tighter than this radius (mm) has kinked or broken: a
solid 0.035" (0.89 mm) wire at R = 1 mm would strain its surface by r / R = 45 %, far past
the ~8 % nitinol and < 1 % steel take elastically, and the tightest shapes made on
purpose, J-tips, have R = 1.5–3 mm. A tighter bend in the data is the centerline in cm or
inches sent as mm (every radius 10 or 25.4 times too small). On the 300 simulated frames the bend
(:func:`tightest_bend`, noise discounted) was never tighter than 25 mm (as read, 6 mm);
on 180 simulated J-tipped wires (R = 1.5–5 mm, 0–0.25 mm noise) never below 1.25 mm, and
the same in cm or inches always below 1 mm (at most 0.93 and 0.61 mm).
Frames whose tightest bend is wider than 10 mm (25 mm) do not show cm (inches) this way:
:data:`MAX_PLAUSIBLE_FORCE_MN` is then what catches them, when the forces are not small."""
BEND_NOISE_SHARE = 0.03
""":func:`tightest_bend` reads the bend over windows long enough that the noise's own
turning (one standard deviation) reads this share of the curvature 1 /
:data:`MIN_PLAUSIBLE_BEND_RADIUS_MM` inside the centerline."""
BEND_NOISE_SD = 4.0
"""A bend is too tight only when it is so by this many standard deviations of what the
noise alone reads at that point (one-sided 3e-5 for a plane curve, 3e-4 in 3D)."""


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
                     f"a fluoroscopy image shows; if the coordinates are pixels, {PIXELS_TO_MM}")
    notes += unit_notes(problem, model)
    pts = np.asarray(problem.points_mm, dtype=float)
    if np.all(pts == np.round(pts)) and np.median(np.linalg.norm(np.diff(pts, axis=0),
                                                                 axis=1)) <= 1.5:
        notes.append("centerline.units: every coordinate is a whole number about 1 apart, as "
                     f"pixel coordinates are; if they are pixels, {PIXELS_TO_MM}")
    known = problem.method == "known" or (problem.method == "auto"
                                          and bool(problem.contacts.known_positions_mm))
    if problem.solver and known:
        notes.append(f"solver: {problem.solver!r} is not used with known positions (their "
                     "small QPs are solved by DAQP, Clarabel as fallback)")
    return notes


def bend_window_mm(noise_mm: float, spacing_mm: float) -> float:
    """The half-width w (mm) of the windows of :func:`tightest_bend` for points ``spacing_mm``
    apart with ``noise_mm`` per coordinate.

    A line fitted to the n = w / h points of a window turns by σ √(12 h / w³) (one SD)
    under the noise alone; two windows side by side, a distance w apart, read the
    curvature √2 σ √(12 h) / w^2.5, which w makes :data:`BEND_NOISE_SHARE` of 1 /
    :data:`MIN_PLAUSIBLE_BEND_RADIUS_MM`; at least three spacings. At 0.25 mm noise and
    0.38 mm spacing w is 3.6 mm, at the 0.01 mm floor 1.1 mm (three spacings), and for
    0.1 mm noise and 0.38 mm spacing read in cm (0.01 mm, 0.038 mm) 0.63 mm.
    """
    kappa = BEND_NOISE_SHARE / MIN_PLAUSIBLE_BEND_RADIUS_MM
    w = (np.sqrt(2.0) * noise_mm * np.sqrt(12.0 * spacing_mm) / kappa) ** 0.4
    return float(max(w, 3.0 * spacing_mm))


class Bend(NamedTuple):
    """The tightest bend of a centerline (:func:`tightest_bend`)."""

    radius_mm: float
    """Its radius as read (mm); ``inf`` when the centerline is too short to tell."""
    s_mm: float
    """Where (mm from the tip, as the reply's s)."""
    upper_mm: float
    """The largest radius the noise leaves possible there (:data:`BEND_NOISE_SD` SDs)."""


def tightest_bend(cl: Centerline, smoothing: Smoothing | None = None) -> Bend:
    """The tightest bend of a centerline: where its curvature, less
    :data:`BEND_NOISE_SD` times what noise alone reads there, is largest.

    At each point the measured points of the arclength windows [s − w, s] and [s, s + w]
    (:func:`bend_window_mm`; shortened at the ends, to no less than w / 2) are fitted by
    a line each (least squares in s); the curvature is the angle between the lines over
    the distance between the windows' centres. On a circle that is 1 / its radius (each
    line is the chord of its arc); elsewhere an average over about 2 w, so never much
    more than the largest curvature. Its noise, from the model-free noise of the points
    (at least the resolution floor) and the lines' spread of s, is known point by point:
    small inside, larger on the short windows at the ends.
    It reads the measured points, not the smoothed curve: the smoothing window (≥ 4 mm)
    would round off the very bends, a few tenths of a mm long, of a centerline in cm.
    The arclength is that of the default smoothing whatever ``smoothing`` the request
    asks for (``cl.s_mm`` when it is the default): the chords of raw noisy points would
    scramble it. Along a bend shorter than that window it cuts the corner a little, so a
    radius there reads up to 10 % tight (a noise-free 1.5 mm J-tip reads 1.45 mm, a 1 mm
    circle 0.94 mm, 1.05 mm with the noise discounted).
    """
    p, s = cl.raw_mm, cl.s_mm
    if smoothing is not None and smoothing != Smoothing():
        s = arclength(smooth(p, Smoothing(), cl.noise_sigma_mm))
        if np.any(np.diff(s) <= 0):
            s = cl.s_mm
    n = len(s)
    sigma = max(cl.noise_sigma_mm, SIGMA_FLOOR_MM)
    w = bend_window_mm(sigma, float(np.median(np.diff(s))))
    lo = np.searchsorted(s, s - w, side="left")
    hi = np.searchsorted(s, s + w, side="right") - 1
    i = np.arange(n)
    ok = ((s - s[lo] >= 0.5 * w - 1e-12) & (s[hi] - s >= 0.5 * w - 1e-12)
          & (i - lo >= 2) & (hi - i >= 2))
    if not np.any(ok):
        return Bend(float("inf"), float("nan"), float("inf"))
    i, lo, hi = i[ok], lo[ok], hi[ok]
    s0 = s - s[0]
    cum = [np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])
           for a in (np.ones(n), s0, s0 * s0, p, s0[:, None] * p)]

    def line(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre s, direction dp/ds and the SD of its angle (rad) under the noise, of the
        least-squares line through points a..b."""
        c, cs, css, cp, csp = (x[b + 1] - x[a] for x in cum)
        ms, mp = cs / c, cp / c[:, None]
        sxx = css - cs * ms
        slope = (csp - cs[:, None] * mp) / sxx[:, None]
        return ms, slope, sigma / np.sqrt(sxx) / np.linalg.norm(slope, axis=1)

    with np.errstate(divide="ignore", invalid="ignore"):
        m1, d1, e1 = line(lo, i)
        m2, d2, e2 = line(i, hi)
        if p.shape[1] == 2:
            cross = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
        else:
            cross = np.linalg.norm(np.cross(d1, d2), axis=1)
        kappa = np.arctan2(cross, np.einsum("ij,ij->i", d1, d2)) / (m2 - m1)
        sure = kappa - BEND_NOISE_SD * np.hypot(e1, e2) / (m2 - m1)
    sure[~np.isfinite(sure)] = -np.inf  # a window whose line has no direction
    k = int(np.argmax(sure))
    return Bend(float(1.0 / kappa[k]) if kappa[k] > 0 else float("inf"), float(s[i[k]]),
                float(1.0 / sure[k]) if sure[k] > 0 else float("inf"))


def unit_notes(problem: Problem, model: RodModel) -> list[str]:
    """Coordinates in the wrong unit, seen from the noise and the bends of the points:
    noise above :data:`MAX_PLAUSIBLE_NOISE_MM` (pixels, or 0.1 mm units) and a bend
    tighter than :data:`MIN_PLAUSIBLE_BEND_RADIUS_MM` (cm or inches)."""
    notes = []
    noise = point_noise_mm(model)
    if noise > MAX_PLAUSIBLE_NOISE_MM:
        notes.append(f"centerline.units: the points scatter by {noise:.3g} mm per coordinate "
                     "(fit.point_noise_mm), more than the segmentation of a fluoroscopy image "
                     "errs (about one pixel, 0.1–0.5 mm); if the coordinates are pixels, "
                     f"{PIXELS_TO_MM}, and if they are in 0.1 mm or another unit, convert them "
                     "to mm")
    radius, at_s, upper = tightest_bend(model.cl, problem.smoothing)
    if upper < MIN_PLAUSIBLE_BEND_RADIUS_MM:
        notes.append(f"centerline.units: the centerline bends with a radius of {radius:.2g} mm "
                     f"at {at_s:.1f} mm from the tip, tighter than a guidewire or catheter "
                     "bends without kinking (1 mm); if the coordinates are in cm or inches, "
                     "convert them to mm, else check the segmentation there")
    return notes


def output_notes(result: Result) -> list[str]:
    """Warnings about the answer itself."""
    big = [f.magnitude_mN for f in result.forces if f.magnitude_mN > MAX_PLAUSIBLE_FORCE_MN]
    if big:
        return [f"forces: {max(big):.0f} mN is more than a guidewire or catheter can bear "
                f"without kinking; {CHECK_STIFFNESS_AND_UNITS}"]
    return []
