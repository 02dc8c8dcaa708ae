"""What the count rule costs and saves: a search method with its own count against the
same method told the true number of forces, on the frames of ``benchmarks/accuracy.py``.

For every frame the method runs twice: as it is (``min_forces = 1``, ``max_forces = 3``)
and with ``min_forces = max_forces =`` the true count. Printed per family and pooled: the
issues' four figures for both (count right, mean position error of matched forces, mean
relative error of forces ≥ 50 mN, mean magnitude error with a missed force counting its
whole magnitude). For each frame that got too few forces on its own, it also says *why
the force was hidden*: refitting the true positions (``known``) without each true force
in turn, the smallest rise of the residual, against the 1 % point of χ²_d, which is what a
detector told the positions would need. A large rise means the force is visible at its
own position and the other forces, moved, took its place (the search's two-force optimum
fits within the count penalty); a small one, that the force is below the noise even there.

Usage: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/count_oracle.py
[--method global] [--family all] [--noise 0.1] [--frames 40] [--seed 2026]``
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.stats import chi2  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from accuracy import Tier, family_seed, noise_rng  # noqa: E402

from rodforce.solver.evaluation.runs import problem_from_case, run_case  # noqa: E402
from rodforce.solver.evaluation.scoring import Summary  # noqa: E402
from rodforce.solver.evaluation.synthetic import FAMILIES, make_cases  # noqa: E402
from rodforce.solver.methods.estimate import estimate  # noqa: E402


def rise_without_each(case, pts: np.ndarray) -> float:
    """Smallest rise of the ``known`` residual (units of its σ²) when one true force is
    left out and the others stay at their true positions."""
    def rss(s) -> float:
        p = problem_from_case(case, pts, method="known")
        p = replace(p, contacts=replace(p.contacts, known_positions_mm=tuple(map(float, s))))
        return estimate(p).rms_residual_mm ** 2 * pts.size

    full = rss(case.true_s_mm)
    s2 = full / max(pts.size - len(case.true_s_mm) * case.dim - 2 * case.dim, 1)
    return min((rss(np.delete(case.true_s_mm, j)) - full) / s2
               for j in range(len(case.true_s_mm)))


def row(name: str, label: str, s: Summary) -> str:
    return (f"| {name} | {label} | {len(s.frames)} | {100 * s.count_right_rate:.1f} | "
            f"{s.mean_position_error():.2f} | {s.mean_relative_pct(50.0):.2f} | "
            f"{s.mean_magnitude_error():.2f} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="global")
    ap.add_argument("--family", default="all")
    ap.add_argument("--noise", type=float, default=0.1, help="sigma per coordinate (mm)")
    ap.add_argument("--frames", type=int, default=40, help="frames per family")
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args(argv)
    families = FAMILIES if args.family == "all" else tuple(args.family.split(","))
    for fam in families:
        if fam not in FAMILIES:
            ap.error(f"--family: unknown family {fam!r} (one of {', '.join(FAMILIES)})")
    tier = Tier.parse(str(args.noise))
    print(f"{args.method}, noise {tier.label} mm, {args.frames} frames per family, "
          f"seed {args.seed} (the frames of benchmarks/accuracy.py)")
    print("| family | count | frames | count right (%) | mean position (mm) | "
          "rel. error >= 50 mN (%) | mean abs. error (mN) |")
    print("|---|---|---|---|---|---|---|")
    pooled = {"own": Summary(), "told": Summary()}
    rises: list[tuple[float, float]] = []
    for fam in families:
        cases = make_cases(family_seed(args.seed, fam), args.frames, family=fam)
        own, told = Summary(), Summary()
        for i, case in enumerate(cases):
            pts = tier.points(case, noise_rng(args.seed, fam, tier, i))
            K = len(case.true_s_mm)
            _, score = run_case(case, pts, method=args.method)
            _, forced = run_case(case, pts, method=args.method, min_forces=K, max_forces=K)
            own.add(score)
            told.add(forced)
            if score.n_est < K:
                rises.append((rise_without_each(case, pts), chi2.isf(0.01, case.dim)))
        for key, s in (("own", own), ("told", told)):
            pooled[key].frames.extend(s.frames)
            print(row(fam, "own" if key == "own" else "told the truth", s))
    print(row("all", "own", pooled["own"]))
    print(row("all", "told the truth", pooled["told"]))
    visible = [r for r, q in rises if r > q]
    print(f"\nframes with too few forces: {len(rises)}; of these, {len(visible)} had every "
          "true force visible at its own position (rise of the known-position residual "
          "without it above the 1 % point of chi2_d"
          + (f", {min(visible):.1f}-{max(visible):.1f} sigma^2)" if visible else ")")
          + f", {len(rises) - len(visible)} a force below the noise even there")
    return 0


if __name__ == "__main__":
    sys.exit(main())
