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

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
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
ORDER_MEMORY_FRAMES = 8
"""Once a stream or sequence has settled its point order (:class:`OrderMemory`), a frame
read in that order is checked against the other order only when its RMS residual is
more than :data:`ORDER_RMS_RATIO` × the median of the last this many frames read so.
Measured on 48 simulated 30-frame streams with known positions (six scenarios of
:mod:`rodforce.solver.evaluation.sequences`, two each, under white noise of 0.1 and
0.25 mm and a correlated error of 0.1 and 0.2 mm), a frame's RMS was within 1.5× of
that median on all but 2 frames (1.64× at most), so the other order was fitted on 26 of
the 1440 frames (the first frames of the 24 streams not at the noise level, and those
2), against 720 frames with the check of a single frame; and of the 1388 later frames
that the single-frame check would have warned about had they come the wrong way round,
none would have passed the bound so."""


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


def _read(problem: Problem, order: str) -> Problem:
    """``problem``'s points read in ``order``, tip first (``order="tip_to_base"``)."""
    return replace(_reversed(problem) if order == "base_to_tip" else problem,
                   order="tip_to_base")


def _other_order(order: str) -> str:
    return "base_to_tip" if order == "tip_to_base" else "tip_to_base"


def _words(order: str) -> str:
    return order.replace("_", " ")


def _no_check(result: Result) -> list[str]:
    return []


@dataclass
class OrderMemory:
    """The point order as the earlier frames of one stream or sequence settled it, so
    that later frames skip the other order's fit (:func:`orient` inside
    :func:`remembering`; known positions only: without them no orientation is fitted).

    The order of a stream does not change from frame to frame, but a frame could still
    come the other way round (a source that restarts, a mixed-up export), and a frame
    read the wrong way fits worse than the frames before it did; so the rule is:

    1. *Unsettled* (the first frame; or after a frame whose check found the other order
       better): a frame is checked as a single frame is.
    2. A frame whose fit in the given (``auto``: the settled) order is at the noise
       level (within :data:`ORDER_RMS_RATIO` × the floor of :data:`AT_NOISE_SHARE`)
       needs no check, as for a single frame, and settles (or keeps) that order.
    3. A frame whose full check ran and agreed with the given order, or (``auto``)
       decided an order, settles it.
    4. *Settled*: a frame whose RMS is at most :data:`ORDER_RMS_RATIO` × the median RMS
       of the last :data:`ORDER_MEMORY_FRAMES` frames read in the settled order is read
       so without fitting the other order. A fit above that bound runs the full check
       again (rule 3 or 5): a frame that comes the other way round and that the
       single-frame check would catch (it fits ORDER_RMS_RATIO times worse than the
       right way) exceeds the bound unless it would have fitted better than that
       median read the right way, so it is caught on that frame at the cost of one fit.
    5. A full check that finds an explicit order wrong warns as for a single frame and
       unsettles the memory: every frame of a stream sent the wrong way round is
       checked and warned about, as each would be alone.

    So a stream pays for the other order's fit on its first frame not at the noise
    level, on frames that fit worse than the recent ones did, and on frames sent the
    wrong way; at the noise level it never does.

    Attributes
    ----------
    order : str or None
        The ``centerline.order`` setting the memory was settled under; None: unsettled.
    reversed : bool
        ``auto``: the settled order is the input read base first (last point the tip).
    recent_rms_mm : list of float
        RMS residuals (mm) of the last (at most :data:`ORDER_MEMORY_FRAMES`) frames read
        in the settled order.
    why : str or None
        ``auto`` reversed: what the deciding frame's fits said (for later frames' note).
    full_checks : int
        Frames whose other order was fitted (an account for tests and benchmarks).
    """

    order: str | None = None
    reversed: bool = False
    recent_rms_mm: list[float] = field(default_factory=list)
    why: str | None = None
    full_checks: int = 0

    def trusts(self, order: str, rms_mm: float) -> bool:
        """Whether a frame read in the settled order with RMS ``rms_mm`` (mm), under the
        setting ``order``, is read so without a check (rule 4)."""
        return (self.order == order and bool(self.recent_rms_mm)
                and rms_mm <= ORDER_RMS_RATIO * float(np.median(self.recent_rms_mm)))

    def settle(self, order: str, reversed_: bool, rms_mm: float, why: str | None = None
               ) -> None:
        """A frame read in this order with RMS ``rms_mm`` (mm), checked or not (rules
        2–4); ``why``: what decided it, for ``auto`` reversed."""
        if not (self.order == order and self.reversed == reversed_):
            self.order, self.reversed, self.recent_rms_mm, self.why = (
                order, reversed_, [], None)
        self.recent_rms_mm = (self.recent_rms_mm + [float(rms_mm)])[-ORDER_MEMORY_FRAMES:]
        self.why = why or self.why

    def forget(self) -> None:
        """The given order was found wrong (rule 5)."""
        self.order, self.reversed, self.recent_rms_mm, self.why = None, False, [], None


_MEMORY: ContextVar[OrderMemory | None] = ContextVar("rodforce_order_memory", default=None)


@contextmanager
def remembering(memory: OrderMemory | None) -> Iterator[None]:
    """Let :func:`orient` (and so every single-frame estimate) in this block read and
    update ``memory``: the frames of one stream or sequence, solved in frame order.

    A context variable rather than an argument, so that a pluggable single-frame
    estimate ``Problem -> Result`` (the service's, or a test's wrapper) carries it."""
    token = _MEMORY.set(memory)
    try:
        yield
    finally:
        _MEMORY.reset(token)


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
    Neither fits the other orientation when the given one fits at the noise level
    (:data:`AT_NOISE_SHARE`), nor, inside :func:`remembering`, when the earlier frames
    of the stream or sequence have settled the order and this frame fits as well as
    they did (:class:`OrderMemory` states the rule).
    """
    asked = problem.order
    taken = "base_to_tip" if asked == "base_to_tip" else "tip_to_base"
    uses_positions = problem.method in ("known", "auto") and bool(
        problem.contacts.known_positions_mm)
    if uses_positions and "known" in METHODS:
        return _orient_by_fit(problem, asked, taken, _MEMORY.get())
    given = _read(problem, taken)
    model = build_model(given)
    other_name = _other_order(taken)
    flip = False
    note = None
    if given.rest_points_mm is None:  # a pre-shaped tip is curved at rest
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
            return Oriented(given, model, taken, "data")
        flipped = _reversed(given)
        return Oriented(flipped, build_model(flipped), other_name, "data", [
            f"centerline.order: the points were read {_words(other_name)} (last point the "
            f"tip): {note}; set centerline.order to say which end is the tip"])
    if note:
        return Oriented(given, model, taken, "request", [
            f"centerline.order: the points are read {_words(taken)} as requested, but "
            f"{note}: check which end is the tip"])
    return Oriented(given, model, taken, "request")


def _rough_rms(problem: Problem) -> float:
    """The RMS residual (mm) of a ``known`` fit of tip-first ``problem``, made only to be
    compared: no intervals (the chosen fit has them), and ORDER_CHECK_ITERATIONS
    re-linearizations (measured: the RMS ratio of the two orientations after 2 is within
    3 % of the converged one on 18 frames, where the wrong orientation fitted 2.8–13.5×
    worse)."""
    rough = replace(problem, relinearize_iterations=min(ORDER_CHECK_ITERATIONS,
                                                        problem.relinearize_iterations))
    return estimate_known(rough, build_model(problem), intervals=False).rms_residual_mm


def _orient_by_fit(problem: Problem, asked: str, taken: str, memory: OrderMemory | None
                   ) -> Oriented:
    """:func:`orient` with known positions: the orientations' ``known`` fits compared."""
    other_name = _other_order(taken)
    # auto in a stream settled on the input read base first: that order is tried first.
    settled_reversed = (asked == "auto" and memory is not None and memory.order == "auto"
                        and memory.reversed)
    start = other_name if settled_reversed else taken
    given = _read(problem, start)
    model = build_model(given)
    # No fit is much below the noise: a given order that fits within ORDER_RMS_RATIO of
    # this floor cannot be ORDER_RMS_RATIO times worse than the other one, so the other
    # is fitted only when the given one fits worse than that.
    floor = AT_NOISE_SHARE * np.sqrt(model.dim) * point_noise_mm(model)

    def unchecked(rms_mm: float) -> bool:
        """Rules 2 and 4 of :class:`OrderMemory`: no other fit is needed."""
        return rms_mm <= ORDER_RMS_RATIO * floor or (
            memory is not None and memory.trusts(asked, rms_mm))

    if asked != "auto":
        fitted_other: list[float] = []

        def check(result: Result) -> list[str]:
            rms = result.rms_residual_mm
            if unchecked(rms):
                if memory is not None:
                    memory.settle(asked, False, rms)
                return []
            if memory is not None:
                memory.full_checks += 1
            if not fitted_other:
                fitted_other.append(_rough_rms(_reversed(given)))
            if rms > ORDER_RMS_RATIO * fitted_other[0]:
                if memory is not None:
                    memory.forget()
                return [f"centerline.order: the points are read {_words(taken)} as "
                        f"requested, but the known positions fit "
                        f"{rms / fitted_other[0]:.1f} times better with the points read "
                        f"{_words(other_name)}: check which end is the tip"]
            if memory is not None:
                memory.settle(asked, False, rms)
            return []

        return Oriented(given, model, taken, "request", check=check)

    fit = METHODS["known"](given, model)
    rms = fit.rms_residual_mm
    if unchecked(rms):
        if memory is not None:
            memory.settle(asked, settled_reversed, rms)
        if not settled_reversed:
            return Oriented(given, model, taken, "data", known=fit)
        return Oriented(given, model, other_name, "data", [
            f"centerline.order: the points were read {_words(other_name)} (last point the "
            f"tip): {memory.why or 'so it was read'} on an earlier frame of this sequence; "
            "set centerline.order to say which end is the tip"], known=fit)
    if memory is not None:
        memory.full_checks += 1
    # The single frame's rule, whichever order was tried first: the input order unless
    # it fits ORDER_RMS_RATIO times worse than the points read the other way.
    if settled_reversed:
        rms_in, rms_rev = _rough_rms(_reversed(given)), rms
    else:
        rms_in, rms_rev = rms, _rough_rms(_reversed(given))
    flip = rms_in > ORDER_RMS_RATIO * floor and rms_in > ORDER_RMS_RATIO * rms_rev
    why = (f"the known positions fit {rms_in / rms_rev:.1f} times better with the points "
           f"read {_words(other_name)}")
    if memory is not None:
        memory.settle(asked, flip, rms_rev if flip else rms_in, why if flip else None)
    if not flip:
        if settled_reversed:  # the stream turned round: the input order, fitted afresh
            given = _reversed(given)
            return Oriented(given, build_model(given), taken, "data")
        return Oriented(given, model, taken, "data", known=fit)
    if settled_reversed:
        return Oriented(given, model, other_name, "data", [
            f"centerline.order: the points were read {_words(other_name)} (last point the "
            f"tip): {why}; set centerline.order to say which end is the tip"], known=fit)
    flipped = _reversed(given)
    return Oriented(flipped, build_model(flipped), other_name, "data", [
        f"centerline.order: the points were read {_words(other_name)} (last point the "
        f"tip): {why}; set centerline.order to say which end is the tip"])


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
