"""Today's methods under the validation split of centerline error models (issue 22).

Usage::

    python benchmarks/error_model.py --quick          # 5-6 min: 2 frames per family on
                                                      # the reference rows, 1 on the others
    python benchmarks/error_model.py                  # 6-10 min: 6 on the reference rows
    python benchmarks/error_model.py --rows 0,1 --frames 10 --out results.md

Frames are the single-frame benchmark's mix from the nonlinear simulator (planar,
soft-tip, 3D and three-force families; 1–3 forces of 8–577 mN; Coulomb friction), the
same frames under every error row; each row is one error model of the fixed validation
split (:mod:`rodforce.solver.evaluation.error_split`, definitions in
:mod:`rodforce.solver.evaluation.errors`), drawn afresh per frame from seeds keyed by
the model and the frame. Rows 0–3 are the references (0.1 mm white; 0.1 mm RMS Gaussian
σ = 30 mm in every coordinate + 0.02 mm white; rendered images skeletonized and through
a GCV spline), the others the split's drawn models. Image rows use the 2D families only;
their true positions are moved onto the segmented curve (its start's shortfall at the
tip subtracted).

Each frame runs ``known`` (the true positions given) and ``global`` (unknown positions, up
to 3 forces, 1 mm grid) through :func:`rodforce.solver.methods.estimate.estimate`, with
the frame's friction coefficient and a free anchor. Scoring is issue 22's
(:func:`rodforce.solver.evaluation.scoring.score_gated`): Hungarian matching on |Δs| within
15 mm; count right = every true force matched, no estimate left over; spurious =
unmatched estimates per frame; relative error |‖F̂‖ − ‖F‖| / ‖F‖ over true forces ≥ 50 mN
(a missed force 100 %); position error over matched forces; coverage = matched forces
whose true magnitude lies in ``ci95_range_mN``; width = median (hi − lo) / ‖F‖ over
matched forces ≥ 50 mN; time = median wall time of ``estimate`` per frame.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from dataclasses import dataclass, field, replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.run_all import environment_lines  # noqa: E402
from rodforce.solver.evaluation.error_split import (  # noqa: E402
    REFERENCE_MODELS,
    SplitCase,
    validation_cases,
)
from rodforce.solver.evaluation.errors import (  # noqa: E402
    GaussianConvolved,
    WhiteNoise,
    columns,
    realize,
)
from rodforce.solver.evaluation.imaging import shifted_positions  # noqa: E402
from rodforce.solver.evaluation.runs import problem_from_case  # noqa: E402
from rodforce.solver.evaluation.scoring import GatedScore, pool_gated, score_gated  # noqa: E402
from rodforce.solver.evaluation.synthetic import Case  # noqa: E402
from rodforce.solver.methods.common import build_model  # noqa: E402
from rodforce.solver.methods.estimate import estimate  # noqa: E402
from rodforce.solver.methods.noise_recording import recording_noise  # noqa: E402
from rodforce.solver.model.noise_pool import FrameEvidence, pooled_noise  # noqa: E402

METHODS = ("known", "global")
N_REFERENCE = len(REFERENCE_MODELS)
DEFAULT_FRAMES = (6, 1)  # frames per family: reference rows, drawn rows
QUICK_FRAMES = (2, 1)
LARGE_MN = 50.0


@dataclass
class Row:
    """What one error row collected: scores per method, measured error, failures."""

    model: object
    scores: dict[str, list[GatedScore]] = field(default_factory=lambda: defaultdict(list))
    measured_rms_mm: list[float] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)


def measured_rms(points: np.ndarray, case: Case, shift_mm: float) -> float:
    """RMS per coordinate (mm) of a frame's error: point by point when the points are the
    true ones displaced, else (images) the distance to the true curve, √(mean d² / dim)."""
    true = case.points_mm
    if shift_mm == 0.0 and points.shape == true.shape:
        return float(np.sqrt(np.mean((points - true) ** 2)))
    t = np.linspace(0.0, 1.0, len(true))
    dense = np.stack([np.interp(np.linspace(0, 1, 20 * len(true)), t, c) for c in true.T], 1)
    d, _ = cKDTree(dense).query(points)
    return float(np.sqrt(np.mean(d**2) / true.shape[1]))


ERROR_MODELS = ("white", "estimate", "recording", "true", "oracle")
"""How the error model is set (``--error-model``): the default (white noise of the points'
own σ), ``{"kernel": "estimate"}`` (REML on the frame), or the row's true model stated
(rows whose error the solver's kernels represent exactly: white noise and Gaussian
convolution, ℓ = √2 σ in every coordinate; the other rows use the default)."""


ERROR_MODEL_TEXT = {
    "white": "the default: white noise of the points' own model-free σ",
    "estimate": "centerline.error_model {kernel: estimate}: REML on each frame",
    "recording": "one model per row pooled by REML over the row's frames "
                 "(rodforce.estimate_error_model, as a recording does), then stated",
    "true": "each row's own model stated where the solver's kernels represent it "
            "(white, Gaussian convolution in every coordinate); other rows the default",
    "oracle": "one model per row pooled by REML over the row's frames' *true* errors "
              "(points minus the true curve at the nodes' arclength; the anchor's and "
              "stretch nuisance columns the only fixed effects, no forces), then stated",
}


def true_model(model) -> dict | None:
    """The request's ``centerline.error_model`` equal to an error row's own, or None."""
    if isinstance(model, WhiteNoise):
        return {"kernel": "white", "white_mm": model.white_mm}
    if isinstance(model, GaussianConvolved) and not model.normal_only:
        return {"kernel": "squared_exponential", "white_mm": model.white_mm,
                "correlated_mm": model.rms_mm,
                "correlation_length_mm": float(np.sqrt(2.0) * model.length_mm)}
    return None


def solve(case: Case, points: np.ndarray, s_true: np.ndarray, method: str,
          error_model: dict | None = None) -> GatedScore:
    """Run ``method`` on one view of ``case`` and score it against ``s_true`` (mm)."""
    prob = replace(problem_from_case(case, points, method=method), error_model=error_model)
    if method == "known":
        prob = replace(prob, contacts=replace(prob.contacts,
                                              known_positions_mm=tuple(map(float, s_true))))
    t0 = time.perf_counter()
    res = estimate(prob)
    ms = (time.perf_counter() - t0) * 1e3
    ranges = np.array([f.ci95_range_mN or (np.nan, np.nan) for f in res.forces],
                      float).reshape(-1, 2)
    return score_gated(s_true, np.linalg.norm(case.true_forces_mN, axis=1),
                       np.array([f.s_mm for f in res.forces]),
                       np.array([f.magnitude_mN for f in res.forces]), ranges, ms,
                       identifiable=[f.identifiable for f in res.forces])


def _by_row(cases: list[SplitCase], frames: dict, item) -> dict[int, list]:
    """Per row, ``item(case, points, shift_mm)`` of each of its frames under its error
    (frames drawn once into ``frames``, keyed by family and seed)."""
    by_row: dict[int, list] = defaultdict(list)
    for sc in cases:
        key = (sc.family, sc.frame_seed)
        if key not in frames:
            frames[key] = sc.frame()
        case = frames[key]
        real = realize(sc.model, case.points_mm, case.sim.s_mm, sc.rng())
        if real is not None:
            by_row[sc.row].append(item(case, *real))
    return by_row


def pooled_models(cases: list[SplitCase], frames: dict) -> dict[int, dict]:
    """Per row, the error model pooled over its frames' global-search answers."""
    by_row = _by_row(cases, frames,
                     lambda case, pts, _shift: problem_from_case(case, pts, method="global"))
    out = {}
    for row, problems in by_row.items():
        try:
            out[row] = recording_noise(problems).to_request()
        except ValueError:
            continue
    return out


def true_error(case: Case, points: np.ndarray, shift_mm: float) -> FrameEvidence:
    """A frame's actual centerline error on the solver's own nodes, as REML evidence with
    no forces: the prepared points minus the true curve at each node's arclength (the
    smoothed curve's, from its first point, plus the tip shortfall ``shift_mm``); the
    anchor's affine and stretch columns are the fixed effects."""
    model = build_model(problem_from_case(case, points, method="global"))
    true = np.stack([np.interp(model.s + shift_mm, case.sim.s_mm, c)
                     for c in np.asarray(case.points_mm, float).T], 1)
    E = model.cl.raw_mm - true
    return FrameEvidence(E, np.zeros((E.size, 0)), model.N, model.s, None)


def oracle_models(cases: list[SplitCase], frames: dict,
                  fitted: dict | None = None) -> dict[int, dict]:
    """Per row, the error model pooled by REML over its frames' true errors
    (:func:`true_error`); ``fitted`` (if given) gets each row's :class:`NoiseModel`."""
    by_row = _by_row(cases, frames, true_error)
    out = {}
    for row, evidence in by_row.items():
        model = pooled_noise(evidence)
        if fitted is not None:
            fitted[row] = model
        out[row] = model.to_request()
    return out


def run(cases: list[SplitCase], deadline_s: float | None, log=sys.stderr,
        error_model: str = "white", stated_models: dict | None = None
        ) -> tuple[dict[int, Row], bool]:
    """Every case, frame index first (a deadline thins every row alike); the rows' pooled
    models (``recording``, ``oracle``) go into ``stated_models`` when given."""
    t0 = time.perf_counter()
    rows: dict[int, Row] = {}
    frames: dict[tuple[str, int], Case] = {}
    truncated = False
    pooled = (pooled_models(cases, frames) if error_model == "recording"
              else oracle_models(cases, frames) if error_model == "oracle" else {})
    if stated_models is not None:
        stated_models.update(pooled)
    for k, sc in enumerate(sorted(cases, key=lambda c: (c.index, c.row, c.family))):
        row = rows.setdefault(sc.row, Row(sc.model))
        if deadline_s is not None and time.perf_counter() - t0 > deadline_s:
            truncated = True
            continue
        key = (sc.family, sc.frame_seed)
        if key not in frames:
            frames[key] = sc.frame()
        case = frames[key]
        real = realize(sc.model, case.points_mm, case.sim.s_mm, sc.rng())
        if real is None:
            row.failures.append(f"{sc.family} {sc.index}: no curve segmented")
            continue
        points, shift = real
        s_true = np.array(shifted_positions(case.true_s_mm, shift))
        row.measured_rms_mm.append(measured_rms(points, case, shift))
        stated = ({"kernel": "estimate"} if error_model == "estimate"
                  else true_model(sc.model) if error_model == "true"
                  else pooled.get(sc.row))
        for m in METHODS:
            try:
                row.scores[m].append(solve(case, points, s_true, m, stated))
            except Exception as exc:  # reported, not fatal
                row.failures.append(f"{sc.family} {sc.index} {m}: {type(exc).__name__}: {exc}")
                print(f"  row {sc.row} {sc.family} {sc.index} {m}: {exc}", file=log)
        if (k + 1) % 20 == 0:
            print(f"{k + 1}/{len(cases)} frames, {time.perf_counter() - t0:.0f} s", file=log)
    return rows, truncated


def _pct(v: float, digits: int = 1) -> str:
    return "–" if not np.isfinite(v) else f"{100 * v:.{digits}f}"


def _num(v: float, digits: int = 2) -> str:
    return "–" if not np.isfinite(v) else f"{v:.{digits}f}"


HEADER = ("| # | kernel | RMS/coord. (mm) | length (mm) | coords | white (mm) | smoothing "
          "| measured RMS (mm) | frames | known: rel. error ≥ 50 mN (%) | known: 95 % covers "
          "(%) | known: width / F | global: count right (%) | global: spurious / frame "
          "| global: position (mm) | global: rel. error ≥ 50 mN (%) | global: 95 % covers (%) "
          "| global: median ms/frame | known / global: identifiable false ≥ 100 mN (%) "
          "| failed |")


def table(rows: dict[int, Row]) -> str:
    """Markdown: one line per error row, the error stated in its first seven columns."""
    lines = [HEADER, "|" + "---|" * HEADER.count(" | ") + "---|"]
    for i in sorted(rows):
        r = rows[i]
        c = columns(r.model)
        kn, gl = (pool_gated(r.scores.get(m, []), LARGE_MN) for m in METHODS)
        frames = int(max(kn["frames"], gl["frames"])) if r.scores else 0
        lines.append(
            f"| {i} | {c['kernel']} | {c['rms']} | {c['length']} | {c['coords']} | "
            f"{c['white']} | {c['smoothing']} | "
            f"{_num(float(np.mean(r.measured_rms_mm)) if r.measured_rms_mm else np.nan, 3)} | "
            f"{frames} | {_pct(kn['relative_min'])} | {_pct(kn['coverage'])} | "
            f"{_num(kn['width_min'])} | {_pct(gl['count_right'], 0)} | "
            f"{_num(gl['spurious_per_frame'])} | {_num(gl['position_mm'])} | "
            f"{_pct(gl['relative_min'])} | {_pct(gl['coverage'])} | {_num(gl['time_ms'], 0)} | "
            f"{_pct(kn['unidentifiable_large'], 0)} / {_pct(gl['unidentifiable_large'], 0)} | "
            f"{len(r.failures)} |")
    return "\n".join(lines)


def select(frames: tuple[int, int], rows: list[int] | None) -> list[SplitCase]:
    """The validation cases with ``frames`` = (reference rows, drawn rows) per family."""
    return [c for c in validation_cases(max(frames))
            if c.index < frames[0 if c.row < N_REFERENCE else 1]
            and (rows is None or c.row in rows)]


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"{QUICK_FRAMES[0]} frames per family on the reference rows, "
                    f"{QUICK_FRAMES[1]} on the others (a few minutes)")
    ap.add_argument("--frames", type=int, default=None,
                    help=f"frames per family, reference rows (default {DEFAULT_FRAMES[0]})")
    ap.add_argument("--split-frames", type=int, default=None,
                    help=f"frames per family, drawn rows (default {DEFAULT_FRAMES[1]})")
    ap.add_argument("--rows", default=None, help="comma list of row numbers (default all)")
    ap.add_argument("--deadline", type=float, default=None,
                    help="start no new frame after this many seconds")
    ap.add_argument("--out", default=None, help="also write the report to this file")
    ap.add_argument("--error-model", choices=ERROR_MODELS, default="white",
                    help="white: the default; estimate: REML on each frame; recording: "
                    "pooled REML over the row's frames; true: the row's own model stated "
                    "where the solver's kernels represent it; oracle: pooled REML of the "
                    "frames' true errors")
    args = ap.parse_args(argv)
    base = QUICK_FRAMES if args.quick else DEFAULT_FRAMES
    frames = (args.frames or base[0], args.split_frames or base[1])
    rows_wanted = None if args.rows is None else [int(r) for r in args.rows.split(",")]
    t0 = time.perf_counter()
    stated: dict[int, dict] = {}
    rows, truncated = run(select(frames, rows_wanted), args.deadline,
                          error_model=args.error_model, stated_models=stated)
    lines = ["# Today's methods under the validation split of error models (issue 22)", ""]
    lines += environment_lines(f"python benchmarks/error_model.py {' '.join(argv)}")
    lines += [f"- error model: {args.error_model} ({ERROR_MODEL_TEXT[args.error_model]})"]
    lines += [
        f"- frames per family: {frames[0]} on the reference rows (0–{N_REFERENCE - 1}), "
        f"{frames[1]} on the drawn rows; families planar, soft_tip, 3d, three_forces "
        "(image rows: 2D only); wall time "
        f"{time.perf_counter() - t0:.0f} s"
        + ("; **deadline reached: some rows have fewer frames**" if truncated else ""),
        "",
        "RMS/coord.: the correlated part's RMS per coordinate (normal-only errors too); "
        "length: the Gaussian kernel's σ (its error's autocorrelation length is √2 σ), the "
        "Matérn length scale ℓ, or the sinusoids' wavelength range λ; white: independent "
        "noise per coordinate on top. Measured RMS: per coordinate, point by point (images: "
        "distance to the true curve / √2). Scored as issue 22 states (Hungarian on |Δs| "
        "within 15 mm; a missed force counts 100 %; coverage over matched forces; width "
        "over matched forces ≥ 50 mN).",
        "",
        table(rows),
        "",
    ]
    for i in sorted(stated):
        m = stated[i]
        lines.append(f"- row {i} stated: {m['kernel']}, σ_w {m['white_mm']:.4f} mm"
                     + (f", σ_c {m['correlated_mm']:.4f} mm, ℓ "
                        f"{m['correlation_length_mm']:.1f} mm" if m["correlated_mm"] else ""))
    for i in sorted(rows):
        lines += [f"- row {i} failed: {f}" for f in rows[i].failures]
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
