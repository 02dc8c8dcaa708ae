"""Choose the Kalman/RTS baseline's parameters on training sequences (never the reported ones).

Usage::

    python benchmarks/kalman_tune.py [--per-scenario 3] [--noise white|smooth] [--cache FILE]

Draws ``--per-scenario`` 12-frame sequences per scenario from
``make_sequences(TRAIN_SEED + 101 k, …)`` (k the scenario's index; noise
``default_rng([TRAIN_SEED, k, j])``), seeds that ``benchmarks/sequence.py`` (``--seed
2026``: 2026 + 101 k) never reports; solves every frame alone (``/v1/estimate``, ``method:
global``, in-process, exactly as the benchmark's ``single`` mode), then scores the baseline
(:mod:`rodforce.solver.evaluation.kalman`) at every point of its ``GRID`` and prints the
points by :func:`~rodforce.solver.evaluation.kalman.objective` (position mm + rel. error
≥ 50 mN % + 0.1 × frames with a wrong count %), least first.

The objective is scored over *all* frames as issue 22 scores (``score_all_frames`` of
that module: Hungarian matching on |Δs| within 15 mm, a missed force counting 100 %, count
right = every true force matched and no estimate left over); the benchmark's own figures
(over count-right frames) are printed beside it. The chosen point goes into the module's
constants by hand. ``--cache`` keeps the single-frame replies (JSON) so the grid can be
rerun without solving.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from sequence import _client, kalman_replies, run_single, score, summarize  # noqa: E402

from rodforce.solver.evaluation.kalman import (  # noqa: E402
    DEFAULT,
    TRAIN_PER_SCENARIO,
    TRAIN_SEED,
    grid_params,
    objective,
    score_all_frames,
)
from rodforce.solver.evaluation.sequences import SCENARIOS, make_sequences  # noqa: E402

ALL = ("count_right_%", "position_mm", "rel_ge50_%", "spurious_per_frame")
BENCH = ("count_right_%", "position_mm", "rel_ge50_%", "mag_cover_%", "pos_cover_%",
         "id_switches", "spurious_tracks")


def training_set(per_scenario: int, noise: str, n_frames: int = 12) -> list[tuple]:
    """``(scenario, sequence, request)`` for every training sequence."""
    out = []
    for k, scen in enumerate(SCENARIOS):
        seqs = make_sequences(TRAIN_SEED + 101 * k, per_scenario, scen, n_frames=n_frames)
        for j, seq in enumerate(seqs):
            rng = np.random.default_rng([TRAIN_SEED, k, j])
            pts = seq.noisy_frames(rng, noise=noise, sigma_mm=0.1)
            if noise == "smooth":
                pts = [p + rng.normal(0.0, 0.1, p.shape) for p in pts]
            out.append((scen, seq, seq.to_request(pts)))
    return out


def _row(name: str, a: dict, b: dict) -> str:
    return (f"| {name} | {objective(a):.3g} | " + " | ".join(f"{a[c]:.3g}" for c in ALL)
            + " | " + " | ".join(f"{b[c]:.3g}" for c in BENCH) + " |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-scenario", type=int, default=TRAIN_PER_SCENARIO)
    ap.add_argument("--noise", choices=("white", "smooth"), default="white")
    ap.add_argument("--cache", type=Path, default=None, help="single-frame replies (JSON)")
    ap.add_argument("--top", type=int, default=12)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    train = training_set(args.per_scenario, args.noise)
    if args.cache is not None and args.cache.exists():
        singles = json.loads(args.cache.read_text())
    else:
        client = _client()
        singles = [run_single(client, req) for _, _, req in train]
        if args.cache is not None:
            args.cache.write_text(json.dumps(singles))
    if len(singles) != len(train):
        raise SystemExit(f"{args.cache}: {len(singles)} sequences, expected {len(train)}")
    t_solve = time.perf_counter() - t0
    ids: dict[int, int] = {}

    def summary(replies_of) -> tuple[dict, dict]:
        rows, reps = [], []
        for (scen, seq, req), single in zip(train, singles, strict=True):
            reps.append(replies_of(req, single))
            sc = score(seq, reps[-1])
            ids[id(sc)] = seq.n_tracks
            rows.append((scen, sc))
        return score_all_frames([seq for _, seq, _ in train], reps), summarize(rows, ids)

    results = [(p, *summary(lambda req, single, p=p: kalman_replies(req, single, p)))
               for p in grid_params()]
    results.sort(key=lambda r: objective(r[1]))
    print(f"# training: {len(train)} sequences ({args.per_scenario} per scenario, seeds "
          f"{TRAIN_SEED} + 101 k) x 12 frames, noise {args.noise} 0.1 mm; {len(results)} grid "
          f"points; solving {t_solve:.0f} s, total {time.perf_counter() - t0:.0f} s")
    print("all frames (15 mm gate, missed = 100 %): " + ", ".join(ALL)
          + "; then the benchmark's scoring (count-right frames): " + ", ".join(BENCH))
    print("| q_a mm²/s³, q_F mN²/s, min_hits, max_misses | objective | "
          + " | ".join(ALL + BENCH) + " |")
    print("|---" * (len(ALL) + len(BENCH) + 2) + "|")
    print(_row("single frames", *summary(lambda req, single: single)))
    name = lambda p: (f"{p.accel_psd_mm2_s3:g}, {p.force_psd_mN2_s:g}, {p.min_hits}, "  # noqa: E731
                      f"{p.max_misses}")
    for p, a, b in results[: args.top]:
        print(_row(name(p), a, b))
    points = [p for p, _, _ in results]
    rank = points.index(DEFAULT) + 1 if DEFAULT in points else 0
    print(f"module constants ({name(DEFAULT)}): rank {rank} of {len(results)}")
    best = results[0][0]
    print(f"best: ACCEL_PSD_MM2_S3 = {best.accel_psd_mm2_s3:g}, FORCE_PSD_MN2_S = "
          f"{best.force_psd_mN2_s:g}, MIN_HITS = {best.min_hits}, "
          f"MAX_MISSES = {best.max_misses}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
