"""Smoothing window sweep for the ``known`` method (justifies the automatic window).

Usage::

    python benchmarks/smoothing.py [--frames 20]

For each noise tier, prints the mean relative magnitude error (forces >= 50 mN and
all) and the mean magnitude error for the automatic window and fixed windows.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rodforce.solver.evaluation.runs import problem_from_case, score_result  # noqa: E402
from rodforce.solver.evaluation.scoring import Summary  # noqa: E402
from rodforce.solver.evaluation.synthetic import make_cases  # noqa: E402
from rodforce.solver.methods.estimate import estimate  # noqa: E402
from rodforce.solver.problem import Smoothing  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--family", default="planar")
    args = ap.parse_args(argv)
    cases = make_cases(303, args.frames, family=args.family)
    print("| noise (mm) | window | rel. error >= 50 mN (%) | rel. error all (%) | "
          "|F| error (mN) |")
    print("|---|---|---|---|---|")
    for sigma in (0.0, 0.05, 0.1, 0.25):
        for window in (None, 4.0, 8.0, 16.0, 24.0):
            rng = np.random.default_rng(1)
            summ = Summary()
            for c in cases:
                pts = c.noisy_points(sigma, rng) if sigma > 0 else c.sim.points_mm
                p = problem_from_case(c, pts, method="known")
                p = dataclasses.replace(p, smoothing=Smoothing(window_mm=window))
                summ.add(score_result(c, estimate(p)))
            label = "auto" if window is None else f"{window:g} mm"
            print(f"| {sigma} | {label} | {summ.mean_relative_pct(50):.2f} | "
                  f"{summ.mean_relative_pct():.2f} | {summ.mean_magnitude_error():.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
