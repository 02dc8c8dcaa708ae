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
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rodforce.solver.evaluation.extreme import dead_load_cases, interval_outcomes  # noqa: E402


def measure(cases, mu, sigma_mm) -> dict:
    out = interval_outcomes(cases, mu, sigma_mm)
    return {"forces": len(out["covered"]), "coverage_pct": 100 * float(out["covered"].mean()),
            "rel_error_pct": 100 * float(out["relative_error"].mean()),
            "not_identifiable": int((~out["identifiable"]).sum()),
            "median_half_width_pct": 100 * float(np.median(out["half_width"]))}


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
