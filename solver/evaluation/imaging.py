"""Centerlines from simulated X-ray images: render, segment, order (tests and benchmarks).

The pipeline turns a simulated 2D centerline (mm) into the centerline an image-based
tracker would deliver:

1. :func:`render` — a fluoroscopy-like image at ``pixel_mm`` (0.25 mm) per pixel: each
   pixel's counts are ``COUNTS`` (1000) attenuated by ``exp(−MU_PER_MM · path)``, with
   ``path`` (mm) the chord through a wire of ``WIRE_DIAMETER_MM`` (0.889 mm) at that
   pixel's distance from the centerline, then a Gaussian blur of 1 px and Poisson
   noise. The image covers the curve's bounding box plus 5 mm on every side.
2. :func:`centerline` — threshold at mid-range between the darkest and the brightest
   pixel, a binary opening, keep the largest connected blob, skeletonize it
   (``skimage.morphology.skeletonize``) and order the pixels along the longest skeleton
   path; back to mm at the pixel centres. The result is pixel-quantized and its error is
   correlated along the wire, not white.
3. :func:`orient_tip_first` — the path in the tip → base order the solver expects, and
   the *tip shortfall*: how far (mm) the skeleton's first point stops short of the true
   tip (skeletonization eats into the ends). Arclength on the segmented curve starts
   there, so a contact at true arclength ``s`` sits near ``s − shortfall`` on it
   (:func:`shifted_positions`, :func:`known_problem`).

:func:`segmented_points` runs 1–3 on a simulated case. Only :func:`centerline` needs
scikit-image, imported when it runs, so this module imports without it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import ndimage

from rodforce.solver.evaluation.runs import problem_from_case
from rodforce.solver.evaluation.synthetic import WIRE_DIAMETER_MM

if TYPE_CHECKING:
    from rodforce.solver.evaluation.synthetic import Case
    from rodforce.solver.problem import Problem

__all__ = ["COUNTS", "MARGIN_MM", "MIN_POINTS", "MU_PER_MM", "PIXEL_MM", "centerline",
           "known_problem", "orient_tip_first", "render", "segmented_points",
           "shifted_positions"]

PIXEL_MM = 0.25
"""Pixel size (mm per pixel)."""
COUNTS = 1000.0
"""Unattenuated counts per pixel (the Poisson mean of the background)."""
MU_PER_MM = 0.8
"""Linear attenuation of the wire (1/mm)."""
MARGIN_MM = 5.0
"""Margin of the image around the curve's bounding box (mm)."""
MIN_POINTS = 50
"""Fewest centerline points :func:`segmented_points` accepts."""

Pixel = tuple[int, int]


def render(
    points_mm: np.ndarray,
    rng: np.random.Generator,
    pixel_mm: float = PIXEL_MM,
) -> tuple[np.ndarray, np.ndarray]:
    """An X-ray-like image of a 2D centerline.

    Parameters
    ----------
    points_mm : ndarray, shape (n, 2)
        Centerline (x, y) in mm, densely sampled (it is interpolated linearly at 8× the
        sampling before rasterizing).
    rng : numpy.random.Generator
        Source of the Poisson noise (one ``rng.poisson`` draw per image).
    pixel_mm : float
        Pixel size (mm per pixel).

    Returns
    -------
    image : ndarray, shape (rows, cols), float
        Counts per pixel; row ``i`` is y, column ``j`` is x. The wire is dark:
        ``COUNTS · exp(−0.71)`` ≈ 490 counts on its axis before the blur, about 550
        after it, against ``COUNTS`` off it.
    origin_mm : ndarray, shape (2,)
        (x, y) in mm of the centre of pixel (0, 0): pixel (i, j) is at
        ``origin_mm + pixel_mm · (j, i)``.
    """
    points_mm = np.asarray(points_mm, float)
    if points_mm.ndim != 2 or points_mm.shape[1] != 2:
        raise ValueError(f"render needs 2D points (n, 2), got shape {points_mm.shape}")
    lo = points_mm.min(0) - MARGIN_MM
    shape = np.ceil((points_mm.max(0) + MARGIN_MM - lo) / pixel_mm).astype(int)
    t = np.linspace(0.0, 1.0, len(points_mm))
    tt = np.linspace(0.0, 1.0, 8 * len(points_mm))
    dense = np.stack([np.interp(tt, t, points_mm[:, k]) for k in range(2)], axis=1)
    outside = np.ones(shape[::-1], bool)
    ij = np.round((dense - lo) / pixel_mm).astype(int)
    outside[ij[:, 1], ij[:, 0]] = False
    dist = ndimage.distance_transform_edt(outside) * pixel_mm  # mm to the centerline
    r = WIRE_DIAMETER_MM / 2
    path = 2.0 * r * np.sqrt(np.clip(1.0 - (dist / r) ** 2, 0.0, None))  # chord, mm
    image = ndimage.gaussian_filter(COUNTS * np.exp(-MU_PER_MM * path), 1.0)
    return rng.poisson(image).astype(float), lo


def _neighbours(p: Pixel, pixels: set[Pixel]) -> list[Pixel]:
    """The 8-connected neighbours of pixel ``p`` (row, col) that are in ``pixels``."""
    y, x = p
    return [(y + a, x + b) for a in (-1, 0, 1) for b in (-1, 0, 1)
            if (a or b) and (y + a, x + b) in pixels]


def _farthest(start: Pixel, pixels: set[Pixel]) -> tuple[Pixel, dict[Pixel, Pixel | None]]:
    """Breadth-first search from ``start``: the last pixel reached (the farthest in
    steps) and each reached pixel's predecessor (``start``'s is None)."""
    prev: dict[Pixel, Pixel | None] = {start: None}
    queue = [start]
    for p in queue:
        for q in _neighbours(p, pixels):
            if q not in prev:
                prev[q] = p
                queue.append(q)
    return queue[-1], prev


def centerline(
    image: np.ndarray,
    origin_mm: np.ndarray,
    pixel_mm: float = PIXEL_MM,
) -> np.ndarray | None:
    """Segment a dark wire in ``image``: its centerline ordered along the wire, in mm.

    Threshold at ``(max + min) / 2``, a binary opening, keep the largest connected
    blob, ``skimage.morphology.skeletonize`` it and walk the longest path of the
    skeleton (two breadth-first searches: from an end to the farthest pixel ``a``,
    from ``a`` to the farthest pixel ``b``). Needs scikit-image.

    Parameters
    ----------
    image : ndarray, shape (rows, cols)
        Counts per pixel, the wire darker than the background (as :func:`render` gives).
    origin_mm : ndarray, shape (2,)
        (x, y) in mm of the centre of pixel (0, 0).
    pixel_mm : float
        Pixel size (mm per pixel).

    Returns
    -------
    ndarray, shape (m, 2), or None
        The skeleton pixels' centres (x, y) in mm, from one end of the path to the
        other; which end comes first is arbitrary (see :func:`orient_tip_first`).
        None when nothing is below the threshold or the skeleton has fewer than two
        ends (a closed loop).
    """
    from skimage.morphology import skeletonize

    mask = ndimage.binary_opening(image < (image.max() + image.min()) / 2)
    lab, n = ndimage.label(mask)
    if n == 0:
        return None
    mask = lab == 1 + int(np.argmax(ndimage.sum(mask, lab, range(1, n + 1))))
    pixels: set[Pixel] = set(zip(*np.nonzero(skeletonize(mask)), strict=True))
    ends = [p for p in pixels if len(_neighbours(p, pixels)) == 1]
    if len(ends) < 2:
        return None
    a, _ = _farthest(ends[0], pixels)
    b, prev = _farthest(a, pixels)
    path: list[Pixel] = []
    p: Pixel | None = b
    while p is not None:
        path.append(p)
        p = prev[p]
    return np.array([[x, y] for y, x in path], float) * pixel_mm + np.asarray(origin_mm)


def orient_tip_first(points_mm: np.ndarray, tip_mm: np.ndarray) -> tuple[np.ndarray, float]:
    """Order a segmented centerline tip → base and measure how short of the tip it starts.

    Parameters
    ----------
    points_mm : ndarray, shape (m, 2)
        Segmented centerline (mm), either end first.
    tip_mm : ndarray, shape (2,)
        The true distal tip (mm).

    Returns
    -------
    points_mm : ndarray, shape (m, 2)
        The same points (mm), reversed if the last one was nearer the tip.
    tip_shortfall_mm : float
        Distance (mm) from the first point to the true tip.
    """
    tip_mm = np.asarray(tip_mm, float)
    if np.linalg.norm(points_mm[0] - tip_mm) > np.linalg.norm(points_mm[-1] - tip_mm):
        points_mm = points_mm[::-1]
    return points_mm, float(np.linalg.norm(points_mm[0] - tip_mm))


def shifted_positions(true_s_mm: Sequence[float] | np.ndarray, tip_shortfall_mm: float
                      ) -> tuple[float, ...]:
    """Contact arclengths on a segmented curve that starts ``tip_shortfall_mm`` past the tip.

    Parameters
    ----------
    true_s_mm : sequence of float or ndarray, shape (K,)
        True contact arclengths from the tip (mm).
    tip_shortfall_mm : float
        From :func:`orient_tip_first` (mm).

    Returns
    -------
    tuple of float, length K
        ``max(0, s − tip_shortfall_mm)`` for each ``s`` (mm), in the given order.
    """
    return tuple(max(0.0, float(s) - tip_shortfall_mm) for s in true_s_mm)


def segmented_points(
    case: Case,
    rng: np.random.Generator,
    pixel_mm: float = PIXEL_MM,
    min_points: int = MIN_POINTS,
) -> tuple[np.ndarray, float] | None:
    """Render a simulated 2D case, segment it and order the centerline tip → base.

    Parameters
    ----------
    case : rodforce.solver.evaluation.synthetic.Case
        A 2D case; ``case.sim.points_mm`` (n, 2) mm, tip → base, is rendered.
    rng : numpy.random.Generator
        Source of the image noise (one Poisson draw per call).
    pixel_mm : float
        Pixel size (mm per pixel).
    min_points : int
        Fewest centerline points accepted.

    Returns
    -------
    (points_mm, tip_shortfall_mm) or None
        ``points_mm`` (m, 2) mm, tip → base; ``tip_shortfall_mm`` (mm) from the first
        point to the true tip. None when segmentation finds no open curve of at least
        ``min_points`` points. Needs scikit-image.
    """
    pts = centerline(*render(case.sim.points_mm, rng, pixel_mm), pixel_mm)
    if pts is None or len(pts) < min_points:
        return None
    return orient_tip_first(pts, case.sim.points_mm[0])


def known_problem(case: Case, points_mm: np.ndarray, tip_shortfall_mm: float,
                  **kw: Any) -> Problem:
    """A ``known``-method :class:`~rodforce.solver.problem.Problem` on a segmented centerline.

    As :func:`rodforce.solver.evaluation.runs.problem_from_case` with ``method="known"``,
    the contact positions being the true ones moved onto the segmented curve
    (:func:`shifted_positions`).

    Parameters
    ----------
    case : rodforce.solver.evaluation.synthetic.Case
    points_mm : ndarray, shape (m, 2)
        Segmented centerline (mm), tip → base (from :func:`segmented_points`).
    tip_shortfall_mm : float
        From :func:`segmented_points` (mm).
    **kw
        Passed on to ``problem_from_case`` (``anchor``, Problem fields).
    """
    prob = problem_from_case(case, points_mm, method="known", **kw)
    return replace(prob, contacts=replace(
        prob.contacts, known_positions_mm=shifted_positions(case.true_s_mm, tip_shortfall_mm)))
