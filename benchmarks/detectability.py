"""Count of forces, split into what the method missed and what the data could not show.

For every simulated frame each search method (``global``, ``convex``, ``paper``) picks a
number of forces. A frame that got fewer forces than it has is checked against its
truth (:func:`rodforce.solver.evaluation.runs.missed_force_drop`): if even the true positions,
fitted
by ``known``, lower the residual of the chosen count by less than the count penalty,
no rule at the methods' 1 % false-alarm rate could have seen the missing force, and
the frame is *below the noise*. Printed per family and pooled: frames, count right,
frames below the noise, count right among the others (where a method, not the data,
decides), and frames with a spurious force.

Usage: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/detectability.py
[--method global,convex] [--family all] [--noise 0.1] [--frames 20] [--seed 2026]``
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rodforce.solver.evaluation.runs import missed_force_drop, run_case  # noqa: E402
from rodforce.solver.evaluation.synthetic import make_cases  # noqa: E402

FAMILIES = ("planar", "3d", "soft_tip", "three_forces", "preshaped")


@dataclass
class Tally:
    """Counts over frames of one (family, method)."""

    frames: int = 0
    right: int = 0
    below_noise: int = 0
    spurious: int = 0

    def add(self, other: Tally) -> None:
        for name in ("frames", "right", "below_noise", "spurious"):
            setattr(self, name, getattr(self, name) + getattr(other, name))

    def row(self, family: str, method: str) -> str:
        rest = self.frames - self.below_noise
        rate = 100.0 * self.right / max(self.frames, 1)
        rate_rest = 100.0 * self.right / rest if rest else float("nan")
        return (f"| {family} | {method} | {self.frames} | {rate:.1f} | {self.below_noise} | "
                f"{rate_rest:.1f} | {self.spurious} |")


def tally_frame(case, pts: np.ndarray, method: str) -> Tally:
    """One frame's contribution: count right, below the noise, or spurious."""
    res, score = run_case(case, pts, method=method)
    out = Tally(frames=1, right=int(score.n_est == score.n_true),
                spurious=int(score.n_est > score.n_true))
    check = missed_force_drop(case, pts, res, score)
    if check is not None and check[0] < check[1]:
        out.below_noise = 1
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="global,convex")
    ap.add_argument("--family", default="all")
    ap.add_argument("--noise", type=float, default=0.1, help="sigma per coordinate (mm)")
    ap.add_argument("--frames", type=int, default=20, help="frames per family")
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args(argv)
    methods = [m for m in args.method.split(",") if m]
    families = FAMILIES if args.family == "all" else tuple(args.family.split(","))
    for fam in families:
        if fam not in FAMILIES:
            ap.error(f"--family: unknown family {fam!r} (one of {', '.join(FAMILIES)})")
    print(f"noise {args.noise} mm, {args.frames} frames per family, seed {args.seed}")
    print("| family | method | frames | count right (%) | below the noise | "
          "count right among the others (%) | spurious |")
    print("|---|---|---|---|---|---|---|")
    pooled = {m: Tally() for m in methods}
    for i, fam in enumerate(families):
        cases = make_cases(args.seed + i, args.frames, family=fam)
        rng = np.random.default_rng(args.seed + 100 + i)
        views = [c.noisy_points(args.noise, rng) for c in cases]
        for method in methods:
            t = Tally()
            for case, pts in zip(cases, views, strict=True):
                t.add(tally_frame(case, pts, method))
            pooled[method].add(t)
            print(t.row(fam, method))
    for method in methods:
        print(pooled[method].row("all", method))
    return 0


if __name__ == "__main__":
    sys.exit(main())
