"""Per-frame view of the image rows under three error models: default, pooled, oracle.

Usage::

    python benchmarks/error_oracle.py --rows 3 --frames 6      # ~2 min

For every frame of the chosen validation rows (:mod:`benchmarks.error_model`'s frames and
draws) ``global`` is run with the default error model (white, the points' own σ), with
the row's model pooled over its frames' white-noise answers (``recording``) and with the
row's *oracle* model: pooled REML of the frames' true errors, no forces
(:func:`benchmarks.error_model.oracle_models`). Each line gives the true forces (s, |F|),
each model's answer and whether its count is right (every true force matched within
15 mm, nothing left over), and the frame's true error: its RMS per coordinate along and
across the wire and the RMS of its residual after the anchor's nuisance columns.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dataclasses import replace  # noqa: E402

from benchmarks.error_model import (  # noqa: E402
    oracle_models,
    pooled_models,
    select,
    true_error,
)
from rodforce.solver.evaluation.errors import realize  # noqa: E402
from rodforce.solver.evaluation.imaging import shifted_positions  # noqa: E402
from rodforce.solver.evaluation.runs import problem_from_case  # noqa: E402
from rodforce.solver.evaluation.scoring import score_gated  # noqa: E402
from rodforce.solver.methods.estimate import estimate  # noqa: E402


def search(case, points, s_true, error_model):
    """``global`` on one view; (count right, estimated s, estimated |F|)."""
    res = estimate(replace(problem_from_case(case, points, method="global"),
                           error_model=error_model))
    s = np.array([f.s_mm for f in res.forces])
    f = np.array([f.magnitude_mN for f in res.forces])
    g = score_gated(s_true, np.linalg.norm(case.true_forces_mN, axis=1), s, f,
                    np.full((len(s), 2), np.nan), 0.0)
    return g.n_matched == g.n_true == g.n_est, s, f


def _forces(s, f) -> str:
    return " ".join(f"{a:.0f}:{b:.0f}" for a, b in zip(s, f, strict=True)) or "none"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default="3")
    ap.add_argument("--frames", type=int, default=6)
    args = ap.parse_args(argv)
    rows = [int(r) for r in args.rows.split(",")]
    cases = select((args.frames, 1), rows)
    frames: dict = {}
    fitted: dict = {}
    models = {"default": {}, "recording": pooled_models(cases, frames),
              "oracle": oracle_models(cases, frames, fitted)}
    for row in rows:
        for name in ("recording", "oracle"):
            print(f"row {row} {name}: {models[name].get(row)}")
    print("| row | frame | true s:|F| (mm:mN) | true error along / across (mm) | residual "
          "after anchor (mm) | default | recording | oracle |")
    print("|---|---|---|---|---|---|---|---|")
    right = {k: 0 for k in models}
    for sc in cases:
        case = frames[(sc.family, sc.frame_seed)]
        real = realize(sc.model, case.points_mm, case.sim.s_mm, sc.rng())
        if real is None:
            continue
        points, shift = real
        s_true = np.array(shifted_positions(case.true_s_mm, shift))
        ev = true_error(case, points, shift)
        # along / across the wire, on the true curve's tangent at the nodes
        true_t = np.stack([np.interp(ev.s_mm + shift, case.sim.s_mm, c)
                           for c in np.asarray(case.sim.tangents, float).T], 1)
        true_t /= np.linalg.norm(true_t, axis=1, keepdims=True)
        along = np.sum(ev.R * true_t, 1)
        across = ev.R - along[:, None] * true_t
        Q, _ = np.linalg.qr(ev.N)
        r = ev.R.reshape(-1)
        r = r - Q @ (Q.T @ r)
        cells = []
        for name, by_row in models.items():
            ok, s, f = search(case, points, s_true, by_row.get(sc.row))
            right[name] += ok
            cells.append(("✓ " if ok else "✗ ") + _forces(s, f))
        print(f"| {sc.row} | {sc.family} {sc.index} | "
              f"{_forces(s_true, np.linalg.norm(case.true_forces_mN, axis=1))} | "
              f"{np.sqrt(np.mean(along**2)):.3f} / {np.sqrt(np.mean(np.sum(across**2, 1))):.3f} | "
              f"{np.sqrt(np.mean(r**2)):.3f} | " + " | ".join(cells) + " |", flush=True)
    print("count right: " + ", ".join(f"{k} {v}" for k, v in right.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
