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
The pipeline is :mod:`rodforce.solver.evaluation.imaging`.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rodforce.solver.fit.support_fit as support_fit  # noqa: E402
from rodforce.solver.evaluation.imaging import (  # noqa: E402
    PIXEL_MM,
    known_problem,
    segmented_points,
)
from rodforce.solver.evaluation.synthetic import make_cases  # noqa: E402
from rodforce.solver.methods.estimate import estimate  # noqa: E402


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
            seg = segmented_points(case, rng)
            if seg is None:
                continue
            prob = known_problem(case, *seg)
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
