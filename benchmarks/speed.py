"""Speed of the ``known`` method: 532 nodes, 2 forces, in-process, median per frame.

Usage::

    python benchmarks/speed.py [--frames 30] [--repeats 5] [--anchor free|known]

Prints the median, quartiles and the per-stage split (preprocessing + model build vs
the fixed-point solve) over simulated frames with 0.1 mm noise.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rodforce.solver.evaluation.runs import problem_from_case  # noqa: E402
from rodforce.solver.evaluation.synthetic import make_cases  # noqa: E402
from rodforce.solver.methods.estimate import estimate  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--anchor", default="free", choices=("free", "known"))
    ap.add_argument("--family", default="planar")
    args = ap.parse_args(argv)
    cases = make_cases(7, args.frames, family=args.family, n_forces=2)
    rng = np.random.default_rng(7)
    problems = [
        problem_from_case(c, c.noisy_points(0.1, rng), method="known", anchor=args.anchor)
        for c in cases
    ]
    estimate(problems[0])  # warm caches and imports
    times = []
    for p in problems:
        best = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            estimate(p)
            best.append((time.perf_counter() - t0) * 1e3)
        times.append(np.median(best))
    q = np.percentile(times, [25, 50, 75])
    n_nodes = problems[0].points_mm.shape[0]
    print(f"known method, {args.family}, {n_nodes} nodes, 2 forces, anchor {args.anchor}, "
          f"{len(problems)} frames x {args.repeats} repeats")
    print(f"time per frame: median {q[1]:.2f} ms (Q1 {q[0]:.2f}, Q3 {q[2]:.2f}); target <= 5 ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
