"""Per-frame time of ``global`` (and ``paper`` on the same frames).

532 nodes, a 1 mm grid over the paper's 0–140 mm search range, 0.1 mm noise, one
thread, in-process (``rodforce.solver.methods.estimate.estimate`` end to end: preprocessing, grid,
search, polish, final fit). Two settings:

- 2 forces: frames with two true forces, ``max_forces = 2`` (target: median ≤ 20 ms);
- 3 forces: frames with three true forces, ``max_forces = 3`` (target: median ≤ 300 ms).

The first frame of each setting is a warm-up (imports, caches) and is not timed.
Prints wall and CPU medians (CPU time is robust to other load on the machine), the
exact search's mean supports examined, and the ratio of ``paper``'s time to
``global``'s on the same frames.

Usage: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/speed_global.py [frames]``
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rodforce.solver.evaluation.runs import problem_from_case  # noqa: E402
from rodforce.solver.evaluation.synthetic import make_cases  # noqa: E402
from rodforce.solver.methods.estimate import METHODS, estimate, load_methods  # noqa: E402

SEED = 2718
SETTINGS = (("2 forces", "planar", 2, 20.0), ("3 forces", "three_forces", 3, 300.0))


def _problem(case, points, method: str, k_max: int):
    prob = problem_from_case(case, points, method=method, max_forces=k_max)
    return replace(prob, contacts=replace(prob.contacts, search_range_mm=(0.0, 140.0),
                                          grid_spacing_mm=1.0))


def _time(problem) -> tuple[float, float, object]:
    """Wall and CPU (this process) milliseconds of one estimate, and the result."""
    t0, c0 = time.perf_counter(), time.process_time()
    res = estimate(problem)
    return (time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3, res


def main(frames: int = 25) -> None:
    load_methods()
    have_paper = "paper" in METHODS
    print(f"frames per setting: {frames}, 532 nodes, grid 1 mm over [0, 140] mm, "
          "sigma 0.1 mm, 1 thread")
    print(f"{'setting':9s} {'method':7s} {'wall med':>9s} {'wall p90':>9s} {'cpu med':>8s} "
          f"{'target':>7s} {'examined':>9s}")
    for label, family, k_max, target in SETTINGS:
        cases = make_cases(SEED, frames + 1, family=family, n_forces=k_max)
        rng = np.random.default_rng(SEED)
        views = [c.noisy_points(0.1, rng) for c in cases]
        medians = {}
        for method in ("global", "paper") if have_paper else ("global",):
            _time(_problem(cases[0], views[0], method, k_max))  # warm-up
            wall, cpu, examined = [], [], []
            for c, p in zip(cases[1:], views[1:], strict=True):
                ms, cpu_ms, res = _time(_problem(c, p, method, k_max))
                wall.append(ms)
                cpu.append(cpu_ms)
                if method == "global":
                    examined.append(res.certificate["supports_examined"])
            medians[method] = float(np.median(wall))
            ok = "" if method != "global" else ("ok" if np.median(wall) <= target else "MISS")
            print(f"{label:9s} {method:7s} {np.median(wall):9.1f} {np.percentile(wall, 90):9.1f} "
                  f"{np.median(cpu):8.1f} {(f'{target:.0f} ' + ok) if ok else '':>7s} "
                  f"{(f'{np.mean(examined):.0f}' if examined else ''):>9s}")
        if have_paper:
            print(f"{label:9s} paper / global time (medians): "
                  f"{medians['paper'] / medians['global']:.1f}x")
        else:
            print(f"{label:9s} paper / global: rodforce.solver.methods.paper not available")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 25)
