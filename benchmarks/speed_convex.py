"""Per-frame time of ``convex`` (and ``paper`` beside it) on simulated frames.

532 nodes, 1 mm grid over the paper's 0–140 mm search range, 0.1 mm noise, single
thread. The first frame of each family warms the compiled-problem cache (a compile
happens once per problem shape and constraint structure, not per frame) and is not
timed. Prints median / p90 per method and the convex stages' medians.

Usage: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/speed_convex.py [frames]``
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from rodforce.solver.evaluation.runs import problem_from_case, score_result  # noqa: E402
from rodforce.solver.evaluation.scoring import Summary  # noqa: E402
from rodforce.solver.evaluation.synthetic import make_cases  # noqa: E402
from rodforce.solver.methods.estimate import estimate  # noqa: E402

FAMILIES = ("planar", "soft_tip", "3d")
SEED = 4242


def _time(problem) -> tuple[float, float, object]:
    """Wall and CPU (this process) milliseconds of one estimate, and the result."""
    t0, c0 = time.perf_counter(), time.process_time()
    res = estimate(problem)
    return (time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3, res


def main(frames: int = 30) -> None:
    print(f"frames per family: {frames}, 532 nodes, grid 1 mm over [0, 140] mm, sigma 0.1 mm")
    print("wall: elapsed time; cpu: this process's CPU time (robust to other load)")
    print(f"{'family':10s} {'method':7s} {'wall med':>9s} {'wall p90':>9s} {'cpu med':>8s} "
          f"{'count ok':>9s} {'relax ms':>9s} {'steps':>6s}")
    for fam in FAMILIES:
        cases = make_cases(SEED, frames + 1, family=fam)
        rng = np.random.default_rng(SEED)
        views = [c.noisy_points(0.1, rng) for c in cases]
        for method in ("convex", "paper"):
            def prob(c, p, method=method):
                return _problem(c, p, method)
            _time(prob(cases[0], views[0]))  # warm-up: compiles, imports
            times, cpu, relax, steps, summ = [], [], [], [], Summary()
            for c, p in zip(cases[1:], views[1:], strict=True):
                ms, cpu_ms, res = _time(prob(c, p))
                times.append(ms)
                cpu.append(cpu_ms)
                steps.append(res.iterations)
                if res.certificate and "relaxation" in res.certificate:
                    relax.append(res.certificate["relaxation"]["solve_ms"])
                summ.add(score_result(c, res))
            print(f"{fam:10s} {method:7s} {np.median(times):9.1f} "
                  f"{np.percentile(times, 90):9.1f} {np.median(cpu):8.1f} "
                  f"{100 * summ.count_right_rate:8.0f}% "
                  f"{(np.median(relax) if relax else float('nan')):9.1f} "
                  f"{np.median(steps):6.0f}")


def _problem(case, points, method):
    from dataclasses import replace

    prob = problem_from_case(case, points, method=method)
    return replace(prob, contacts=replace(prob.contacts, search_range_mm=(0.0, 140.0),
                                          grid_spacing_mm=1.0))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 30)
