"""Intervals on the extreme cases: dead loads nearly along the wire, bent 42–136°.

Usage::

    python benchmarks/extreme.py [--cases 20] [--noise 0,0.1]

For each friction rule a user might send (none, μ = 0.3, which these loads break), one
load or two along nearly one line (``rodforce.solver.evaluation.extreme``), known
positions, free anchor: how often the magnitude's 95 % interval holds the simulator's
magnitude, the mean relative error, how many forces are marked ``identifiable: false``,
and the median interval half-width relative to the magnitude.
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rodforce.solver.evaluation.extreme import dead_load_cases  # noqa: E402
from rodforce.solver.evaluation.runs import run_case  # noqa: E402


def measure(cases, mu, sigma_mm, seed=5) -> dict:
    rng = np.random.default_rng(seed)
    hit, err, loose, half = [], [], [], []
    for case in cases:
        case = replace(case, mu=mu)
        pts = case.noisy_points(sigma_mm, rng) if sigma_mm > 0 else case.sim.points_mm
        res, _ = run_case(case, pts, method="known")
        for force, true in zip(res.forces, case.true_forces_mN, strict=True):
            mag = float(np.linalg.norm(true))
            lo, hi = force.ci95_range_mN
            hit.append(lo <= mag <= hi)
            err.append(abs(force.magnitude_mN - mag) / mag)
            loose.append(force.identifiable is False)
            half.append((hi - lo) / 2 / force.magnitude_mN if force.magnitude_mN else np.inf)
    return {"forces": len(hit), "coverage_pct": 100 * float(np.mean(hit)),
            "rel_error_pct": 100 * float(np.mean(err)), "not_identifiable": int(sum(loose)),
            "median_half_width_pct": 100 * float(np.median(half))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=20, help="cases per row (default 20)")
    ap.add_argument("--noise", default="0,0.1", help="noise tiers, mm (default 0,0.1)")
    args = ap.parse_args()
    print("| loads | friction sent | noise (mm) | forces | coverage | mean rel. error "
          "| not identifiable | median half-width |")
    print("|---|---|---|---|---|---|---|---|")
    for two in (False, True):
        cases = dead_load_cases(77, args.cases, two_forces=two)
        for mu in (None, 0.3):
            for sigma in (float(v) for v in args.noise.split(",")):
                m = measure(cases, mu, sigma)
                print(f"| {2 if two else 1} | {'none' if mu is None else mu} | {sigma:g} "
                      f"| {m['forces']} | {m['coverage_pct']:.1f} % | {m['rel_error_pct']:.1f} % "
                      f"| {m['not_identifiable']} | {m['median_half_width_pct']:.1f} % |",
                      flush=True)


if __name__ == "__main__":
    main()
