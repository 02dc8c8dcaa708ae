"""Stiffness calibration on the nonlinear simulator: profile errors, interval coverage, and
the forces then estimated on held-back frames of the same wires.

Usage::

    python benchmarks/calibrate.py [--wires 20] [--rows all] [--json OUT]

Each row is a scenario: ``--wires`` simulated 200 mm wires
(:mod:`rodforce.solver.evaluation.calibration`: EI 150–5000 N·mm², soft tips of 10–60 mm
at 5–50 % stiffness, one or two dead loads of 50–500 mN at 5–140 mm from the tip per frame,
the first two frames of a soft tip loaded within it), calibrated with ``rodforce.calibrate``
from noisy frames (0.1 mm white noise per coordinate; ``corr``: plus a smooth error of
0.1 mm peak normal to the wire, drawn afresh per frame). The wires are drawn from the
validation seeds below (``numpy.random.default_rng([24, kind, wire])``: wire ``i`` of the rows
of one kind has the same stiffness profile, with other frames and noise), never from the
seeds the method was developed on (``default_rng(0..11)`` and the tests' seeds).

Printed per row: the median and 90th percentile of the EI error (uniform: the constant;
soft tip: tip length in mm, tip and body EI in %), how often the 95 % intervals hold the
truth, and on two held-back frames per wire (one or two contact loads, normal 50–500 mN,
friction μ ≤ 0.3; ``rodforce.estimate`` with the true positions, friction 0.3 / unknown)
the mean relative error of the magnitude of forces ≥ 50 mN (as
:mod:`rodforce.solver.evaluation.scoring` takes it) with the true profile and with the calibrated
one, and their difference in percentage points (the target: within 1).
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

import rodforce  # noqa: E402
from rodforce.solver.evaluation.calibration import make_wire, noisy, request_frames  # noqa: E402

VALIDATION_SEED = 24
ROWS = {
    # name: (wire kind, frames, profile, correlated error mm[, make_wire keywords])
    "uniform-1": ("uniform", 1, "constant", 0.0),
    "uniform-3": ("uniform", 3, "constant", 0.0),
    "uniform-5": ("uniform", 5, "constant", 0.0),
    "uniform-3-corr": ("uniform", 3, "constant", 0.1),
    "soft_tip-5": ("soft_tip", 5, "soft_tip", 0.0),
    "soft_tip-5-corr": ("soft_tip", 5, "soft_tip", 0.1),
    # what the bench procedure buys: the tip's loads in its distal half (longer levers)
    "soft_tip-5-distal": ("soft_tip", 5, "soft_tip", 0.0, {"tip_load_fraction": 0.5}),
    # and three of the five frames loaded within the tip
    "soft_tip-5-3tip": ("soft_tip", 5, "soft_tip", 0.0, {"tip_loaded_frames": 3}),
}
KINDS = ("uniform", "soft_tip")
FRICTION = {"coefficient": 0.3, "sliding": "unknown"}


def force_errors(wire, table, rng, corr_mm: float) -> list[float]:
    """Relative errors (%) of the magnitudes of forces ≥ 50 mN on the wire's held-back
    frames with the EI ``table``; the frames' noise drawn from ``rng``."""
    out = []
    for sim in wire.held_back:
        pts = noisy(sim, rng, 0.1, corr_mm)
        res = rodforce.estimate(pts, table, [float(s) for s in sim.load_s_mm],
                                friction=FRICTION)
        for f, true in zip(res.forces, sim.forces_mN, strict=True):
            mag = float(np.linalg.norm(true))
            if mag >= 50.0:  # the project's relative error: of the magnitude
                out.append(100.0 * abs(f.magnitude_mN - mag) / mag)
    return out


def run_wire(row: int, i: int, kind: str, n_frames: int, profile: str, corr: float,
             wire_kw: dict | None = None) -> dict:
    # Wire i of every row of a kind has the same stiffness profile (drawn first from the
    # same stream), so that rows compare on the same wires; frames and noise differ.
    rng = np.random.default_rng([VALIDATION_SEED, KINDS.index(kind), i])
    wire = make_wire(rng, kind, n_frames, **(wire_kw or {}))
    t0 = time.perf_counter()
    cal = rodforce.calibrate(request_frames(wire, rng, 0.1, corr), profile)
    seconds = time.perf_counter() - t0
    p = cal.profile
    out = {"wire": i, "kind": kind, "body_Nmm2": wire.body_Nmm2, "tip_Nmm2": wire.tip_Nmm2,
           "tip_length_mm": wire.tip_length_mm, "seconds": seconds,
           "warnings": list(cal.warnings)}
    if profile == "constant":
        ei = float(p.bending_stiffness_Nmm2[0, 1])
        lo, hi = p.ci95_Nmm2[0, 1:]
        out.update(ei_error_pct=100 * abs(ei / wire.body_Nmm2 - 1),
                   covered=bool(lo <= wire.body_Nmm2 <= (np.inf if np.isnan(hi) else hi)),
                   half_width_pct=100 * (hi - lo) / 2 / ei if np.isfinite(hi) else np.inf)
    else:
        def inside(iv, v):
            return iv is not None and iv[0] is not None and iv[0] <= v and (
                iv[1] is None or not np.isfinite(iv[1]) or v <= iv[1])
        out.update(
            tip_length_error_mm=abs(p.tip_length_mm - wire.tip_length_mm)
            if p.tip_length_mm is not None else np.inf,
            tip_error_pct=100 * abs(p.tip_Nmm2 / wire.tip_Nmm2 - 1)
            if p.tip_Nmm2 is not None else np.inf,
            body_error_pct=100 * abs(p.body_Nmm2 / wire.body_Nmm2 - 1),
            covered_length=inside(p.tip_length_ci95_mm, wire.tip_length_mm),
            covered_tip=inside(p.tip_ci95_Nmm2, wire.tip_Nmm2),
            covered_body=inside(p.body_ci95_Nmm2, wire.body_Nmm2),
            tip_half_width_pct=_half_pct(p.tip_ci95_Nmm2, p.tip_Nmm2),
            length_half_width_mm=(p.tip_length_ci95_mm[1] - p.tip_length_ci95_mm[0]) / 2
            if p.tip_length_ci95_mm is not None else np.inf)
    frng = np.random.default_rng([VALIDATION_SEED, row, i, 1])
    true_err = force_errors(wire, wire.ei_table, frng, corr)
    frng = np.random.default_rng([VALIDATION_SEED, row, i, 1])  # the same noisy frames
    cal_err = force_errors(wire, p.bending_stiffness_Nmm2.tolist(), frng, corr)
    out.update(force_true_pct=true_err, force_cal_pct=cal_err)
    return out


def _half_pct(iv, v) -> float:
    """Half the width of an interval, in % of ``v`` (inf when open or absent)."""
    if iv is None or v is None or iv[0] is None or iv[1] is None or not np.isfinite(iv[1]):
        return np.inf
    return 100.0 * (iv[1] - iv[0]) / 2 / v


def summarize(name: str, wires: list[dict]) -> dict:
    def q(key, p):
        v = np.array([w[key] for w in wires], dtype=float)
        return float(np.percentile(v, p))

    ft = np.concatenate([w["force_true_pct"] for w in wires])
    fc = np.concatenate([w["force_cal_pct"] for w in wires])
    s = {"row": name, "wires": len(wires), "forces": int(len(ft)),
         "force_true_pct": float(ft.mean()), "force_cal_pct": float(fc.mean()),
         "force_diff_pp": float(fc.mean() - ft.mean()),
         "median_seconds": q("seconds", 50),
         "wires_warned": sum(bool(w["warnings"]) for w in wires)}
    if "ei_error_pct" in wires[0]:
        s.update(ei_median_pct=q("ei_error_pct", 50), ei_p90_pct=q("ei_error_pct", 90),
                 coverage_pct=100 * float(np.mean([w["covered"] for w in wires])),
                 half_width_median_pct=q("half_width_pct", 50))
    else:
        s.update(length_median_mm=q("tip_length_error_mm", 50),
                 length_p90_mm=q("tip_length_error_mm", 90),
                 tip_median_pct=q("tip_error_pct", 50), tip_p90_pct=q("tip_error_pct", 90),
                 body_median_pct=q("body_error_pct", 50), body_p90_pct=q("body_error_pct", 90),
                 coverage_length_pct=100 * float(np.mean([w["covered_length"] for w in wires])),
                 coverage_tip_pct=100 * float(np.mean([w["covered_tip"] for w in wires])),
                 coverage_body_pct=100 * float(np.mean([w["covered_body"] for w in wires])),
                 tip_half_width_median_pct=q("tip_half_width_pct", 50),
                 length_half_width_median_mm=q("length_half_width_mm", 50),
                 no_soft_tip=sum(any("show no soft tip" in x for x in w["warnings"])
                                 for w in wires))
    return s


def table(summaries: list[dict]) -> str:
    lines = ["| row | wires | EI error median / p90 | 95 % covers | soft tip: length / tip / body "
             "error, median (p90) | soft tip: 95 % covers length / tip / body | forces ≥ 50 mN: "
             "true profile / calibrated / difference | median s |",
             "|---|---|---|---|---|---|---|---|"]
    for s in summaries:
        if "ei_median_pct" in s:
            ei = f"{s['ei_median_pct']:.2f} / {s['ei_p90_pct']:.2f} %"
            cov = f"{s['coverage_pct']:.0f} %"
            tip = tipcov = "–"
        else:
            ei = cov = "–"
            tip = (f"{s['length_median_mm']:.2f} mm ({s['length_p90_mm']:.1f}) / "
                   f"{s['tip_median_pct']:.1f} % ({s['tip_p90_pct']:.0f}) / "
                   f"{s['body_median_pct']:.2f} % ({s['body_p90_pct']:.1f})")
            tipcov = (f"{s['coverage_length_pct']:.0f} / {s['coverage_tip_pct']:.0f} / "
                      f"{s['coverage_body_pct']:.0f} %")
        forces = (f"{s['force_true_pct']:.2f} / {s['force_cal_pct']:.2f} % / "
                  f"{s['force_diff_pp']:+.2f} pp ({s['forces']})")
        lines.append(f"| {s['row']} | {s['wires']} | {ei} | {cov} | {tip} | {tipcov} | {forces} "
                     f"| {s['median_seconds']:.2f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--wires", type=int, default=20, help="wires per row (default 20)")
    ap.add_argument("--rows", default="all", help=f"comma-separated, of {', '.join(ROWS)}")
    ap.add_argument("--json", default=None, help="write every wire's numbers here")
    args = ap.parse_args()
    names = list(ROWS) if args.rows == "all" else args.rows.split(",")
    summaries, detail = [], {}
    for name in names:
        kind, n_frames, profile, corr, *kw = ROWS[name]
        row = list(ROWS).index(name)
        wires = [run_wire(row, i, kind, n_frames, profile, corr, *kw)
                 for i in range(args.wires)]
        summaries.append(summarize(name, wires))
        detail[name] = wires
        print(f"{name}: done", file=sys.stderr, flush=True)
    print(table(summaries))
    tips = [s for s in summaries if "tip_median_pct" in s]
    if tips:
        print("\n| soft-tip row | median 95 % half-width: length / tip EI | wires warned "
              "'no soft tip' |\n|---|---|---|")
        for s in tips:
            print(f"| {s['row']} | {s['length_half_width_median_mm']:.2f} mm / "
                  f"{s['tip_half_width_median_pct']:.1f} % | {s['no_soft_tip']} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"summaries": summaries, "wires": detail},
                                              indent=1, default=float))


if __name__ == "__main__":
    main()
