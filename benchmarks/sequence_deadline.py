"""The per-frame deadline of sequences: solver time per frame against ``time_limit_ms``.

Simulated 3D recordings (``rodforce.solver.evaluation.sequences``, scenario ``3d``: one or
two contacts moving along a 3D wire, 532 points, 0.1 mm white noise per coordinate) are
solved with ``contacts.max_forces: 3`` (every window also searches three forces) and
``time_limit_ms`` 200, by the sequence runner as ``POST /v1/estimate/sequence`` runs it
(centred window of 8, and causal). Reports, per mode, each frame's solver time
(``solver.time_ms``: its preparation and search, and the fallback when it fell back):
median, 95th percentile and maximum, the share within 1.5 × the limit, and how many
frames fell back (and why). Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/sequence_deadline.py [--sequences N]
        [--limit-ms 200]
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import sys  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rodforce.app.schemas import EstimateRequest  # noqa: E402
from rodforce.solver.evaluation.sequences import make_sequences  # noqa: E402
from rodforce.solver.methods.estimate import load_methods  # noqa: E402
from rodforce.solver.methods.sequence import Tracking  # noqa: E402
from rodforce.solver.methods.sequence_runner import DEADLINE_SLACK, SequenceRunner  # noqa: E402


def problems_of(seq, rng, limit_ms: float) -> list:
    req = seq.to_request(seq.noisy_frames(rng), max_forces=3)
    shared = {k: v for k, v in req.items() if k not in ("frames", "tracking")}
    return [dataclasses.replace(EstimateRequest(**shared, centerline=f["centerline"])
                                .to_problem(), time_limit_ms=limit_ms)
            for f in req["frames"]]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sequences", type=int, default=3)
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--limit-ms", type=float, default=200.0)
    ap.add_argument("--seed", type=int, default=77)
    args = ap.parse_args(argv)
    load_methods()
    seqs = make_sequences(args.seed, args.sequences, "3d", n_frames=args.frames)
    print(f"# {len(seqs)} 3D recordings x {args.frames} frames, max_forces 3, "
          f"time_limit_ms {args.limit_ms:g}, 0.1 mm white noise")
    print("| mode | frames | p50 ms | p95 ms | max ms | within 1.5x limit | fell back | why |")
    print("|---|---|---|---|---|---|---|---|")
    for causal in (False, True):
        times, why = [], Counter()
        for j, seq in enumerate(seqs):
            problems = problems_of(seq, np.random.default_rng([args.seed, j]), args.limit_ms)
            runner = SequenceRunner(Tracking(window_frames=8, causal=causal))
            for o in runner.solve(problems):
                if o.error is not None:
                    why[f"error {type(o.error).__name__}"] += 1
                    continue
                times.append(o.result.time_ms)
                if o.result.fallback:
                    why[o.result.fallback["kind"]] += 1
        t = np.array(times)
        within = float(np.mean(t <= DEADLINE_SLACK * args.limit_ms)) * 100
        print(f"| {'causal' if causal else 'centred'} | {len(t)} | {np.median(t):.0f} | "
              f"{np.percentile(t, 95):.0f} | {t.max():.0f} | {within:.0f} % | "
              f"{sum(why.values())} | {dict(why) or '-'} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
