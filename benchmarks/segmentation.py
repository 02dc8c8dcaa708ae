"""Centerlines from rendered fluoroscopy-like images: accuracy and interval coverage.

Usage::

    python benchmarks/segmentation.py [--frames 10]   # needs scikit-image

Each simulated shape (planar, soft-tip and three-force families) is rendered as an X-ray
image at 0.25 mm per pixel (a 0.89 mm wire's path length attenuates 1000 counts, 1 px
Gaussian blur, Poisson noise), thresholded at mid-range, skeletonized
(``skimage.morphology.skeletonize``) and ordered along the longest skeleton path; the
result is pixel-quantized and correlated along the wire, not white. ``known`` is given the
true positions (shifted by the skeleton's shortfall at the tip) and scored against the
simulator; coverage is printed with the correlation factor of the intervals off and on.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402
from scipy import ndimage  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rodforce.solver.fit.support_fit as support_fit  # noqa: E402
from rodforce.solver.evaluation.runs import problem_from_case  # noqa: E402
from rodforce.solver.evaluation.synthetic import WIRE_DIAMETER_MM, make_cases  # noqa: E402
from rodforce.solver.methods.estimate import estimate  # noqa: E402

PIXEL_MM = 0.25
COUNTS = 1000.0
MU_PER_MM = 0.8  # attenuation per mm of wire


def render(points_mm: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """An X-ray-like image (rows y, columns x) of a 2D centerline, and its origin (mm)."""
    lo = points_mm.min(0) - 5.0
    shape = np.ceil((points_mm.max(0) + 5.0 - lo) / PIXEL_MM).astype(int)
    t = np.linspace(0.0, 1.0, len(points_mm))
    tt = np.linspace(0.0, 1.0, 8 * len(points_mm))
    dense = np.stack([np.interp(tt, t, points_mm[:, k]) for k in range(2)], axis=1)
    outside = np.ones(shape[::-1], bool)
    ij = np.round((dense - lo) / PIXEL_MM).astype(int)
    outside[ij[:, 1], ij[:, 0]] = False
    dist = ndimage.distance_transform_edt(outside) * PIXEL_MM
    r = WIRE_DIAMETER_MM / 2
    path = 2.0 * r * np.sqrt(np.clip(1.0 - (dist / r) ** 2, 0.0, None))
    image = ndimage.gaussian_filter(COUNTS * np.exp(-MU_PER_MM * path), 1.0)
    return rng.poisson(image).astype(float), lo


def centerline(image: np.ndarray, lo: np.ndarray) -> np.ndarray | None:
    """Threshold, keep the largest blob, skeletonize, order along the longest path (mm)."""
    from skimage.morphology import skeletonize

    mask = ndimage.binary_opening(image < (image.max() + image.min()) / 2)
    lab, n = ndimage.label(mask)
    if n == 0:
        return None
    mask = lab == 1 + int(np.argmax(ndimage.sum(mask, lab, range(1, n + 1))))
    pixels = set(zip(*np.nonzero(skeletonize(mask)), strict=True))

    def neighbours(p):
        y, x = p
        return [(y + a, x + b) for a in (-1, 0, 1) for b in (-1, 0, 1)
                if (a or b) and (y + a, x + b) in pixels]

    def farthest(start):
        prev, queue = {start: None}, [start]
        for p in queue:
            for q in neighbours(p):
                if q not in prev:
                    prev[q] = p
                    queue.append(q)
        return queue[-1], prev

    ends = [p for p in pixels if len(neighbours(p)) == 1]
    if len(ends) < 2:
        return None
    a, _ = farthest(ends[0])
    b, prev = farthest(a)
    path, p = [], b
    while p is not None:
        path.append(p)
        p = prev[p]
    return np.array([[x, y] for y, x in path], float) * PIXEL_MM + lo


def main(argv: list[str] | None = None) -> int:
    try:
        import skimage  # noqa: F401
    except ImportError:
        print("benchmarks/segmentation.py needs scikit-image: pip install scikit-image",
              file=sys.stderr)
        return 2
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10, help="frames per family")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(5)
    covered = {"off": [], "on": []}
    errors = []
    real = support_fit.correlation_factor
    for fam in ("planar", "soft_tip", "three_forces"):
        for case in make_cases(3030 + len(fam), args.frames, family=fam):
            pts = centerline(*render(case.sim.points_mm, rng))
            if pts is None or len(pts) < 50:
                continue
            tip = case.sim.points_mm[0]
            if np.linalg.norm(pts[0] - tip) > np.linalg.norm(pts[-1] - tip):
                pts = pts[::-1]
            short = float(np.linalg.norm(pts[0] - tip))
            prob = problem_from_case(case, pts, method="known")
            prob = replace(prob, contacts=replace(prob.contacts, known_positions_mm=tuple(
                max(0.0, s - short) for s in case.true_s_mm)))
            truth = np.linalg.norm(case.true_forces_mN[np.argsort(case.true_s_mm)], axis=1)
            for label, factor in (("off", lambda *a, **k: 1.0), ("on", real)):
                support_fit.correlation_factor = factor
                try:
                    result = estimate(prob)
                finally:
                    support_fit.correlation_factor = real
                for f, m in zip(result.forces, truth, strict=True):
                    covered[label].append(f.ci95_range_mN[0] <= m <= f.ci95_range_mN[1])
                    if label == "on" and m >= 50.0:
                        errors.append(abs(f.magnitude_mN - m) / m)
    print(f"segmented centerlines ({PIXEL_MM} mm/px), known positions:")
    print(f"  rel. error of forces >= 50 mN: mean {100 * np.mean(errors):.1f} % "
          f"({len(errors)} forces)")
    for label in ("off", "on"):
        print(f"  magnitude 95 % coverage, correlation factor {label}: "
              f"{100 * np.mean(covered[label]):.1f} % of {len(covered[label])} forces")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
