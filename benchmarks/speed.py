"""Per-frame time of every method against issue 23's targets: one table, one run.

Usage::

    python benchmarks/speed.py [--quick] [--frames N] [--budget-s 40] [--dims 2,3]
                               [--anchors free,known] [--baseline REV]
                               [--save benchmarks/results/speed.md]

In-process, one thread (OPENBLAS/MKL/OMP_NUM_THREADS=1), through
:func:`rodforce.solver.methods.estimate.estimate` end to end (checks, preprocessing,
model, search, polish, intervals). Simulated frames of 532 nodes with 0.1 mm white noise
(:func:`rodforce.solver.evaluation.synthetic.make_cases`, seed 2718): 2D ≤ 2 forces
from ``planar`` with two true forces, 2D ≤ 3 from ``three_forces`` (three), 3D ≤ 2 from
``3d`` with two and 3D ≤ 3 from ``3d`` with three (make_cases draws three forces in
different planes when asked). ``known`` and ``paper`` run on the ≤ 2 frames; the search
methods on a 1 mm grid over the paper's 0–140 mm range. Each row is a dimension × the
anchor: ``free`` or ``known`` (the simulator's clamp, ``problem_from_case(anchor=
"known")``).

Each cell: median / p95 wall ms over its frames (the first frame of each cell is a
warm-up, not timed), beside the issue's target; a second table has the CPU-time
medians (``time.process_time``: this process only, so less sensitive to a shared
machine). A cell stops early, with fewer frames, once it has taken ``--budget-s``
(the count says so). Then the ratios: ``known anchor ÷ free anchor`` per cell (medians
on the same frames), ``paper ÷ global`` on the same ≤ 2-force frames, and ``stream ÷
single``: the per-frame time of a live stream (``rodforce.Tracker(...).push``, causal
windows of 8 frames, ``global``, ≤ 2 forces) on a simulated sequence
(:mod:`rodforce.solver.evaluation.sequences`) against ``rodforce.estimate`` on the same
frames one by one (interleaved frame by frame; the first frame of each is a warm-up).

``--baseline REV`` times git revision REV's code on the same frames with the same
settings (a temporary worktree, :mod:`benchmarks.baseline`) before and after this code,
and adds a table of CPU medians now ÷ the mean of the baseline's two (the machine's
speed drifts within minutes); the global method's own split of each frame (grid,
search, polish, count rule, final fit with its intervals) is tabled too.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass, field, replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

# Appended, not inserted: under --baseline the child's rodforce comes from PYTHONPATH.
sys.path.append(str(Path(__file__).resolve().parents[1]))

import rodforce  # noqa: E402
from benchmarks.baseline import checkout, revision, run_child  # noqa: E402
from benchmarks.run_all import environment_lines  # noqa: E402
from rodforce.solver.evaluation.runs import problem_from_case  # noqa: E402
from rodforce.solver.evaluation.sequences import make_sequences  # noqa: E402
from rodforce.solver.evaluation.synthetic import make_cases  # noqa: E402
from rodforce.solver.methods.estimate import METHODS, estimate, load_methods  # noqa: E402
from rodforce.solver.problem import Problem  # noqa: E402

SEED = 2718
SIGMA_MM = 0.1
GRID_MM = 1.0
SEARCH_RANGE_MM = (0.0, 140.0)
DIMS = (2, 3)
ANCHORS = ("free", "known")
FAMILIES = {(2, 2): ("planar", 2), (2, 3): ("three_forces", 3),
            (3, 2): ("3d", 2), (3, 3): ("3d", 3)}
"""(dim, at most this many forces) -> (make_cases family, true forces)."""
QUICK_FRAMES = 2
STREAM_WINDOW = 8
STREAM_QUICK_FRAMES = 3


@dataclass(frozen=True)
class Column:
    """A column of the table: a method with at most ``k_max`` forces, and the issue's
    targets (ms) per dimension: median and p95 (None: no target)."""

    key: str
    title: str
    method: str
    k_max: int
    median_target: dict[int, float | None]
    p95_target: dict[int, float | None]
    frames: dict[int, int]
    """Default frames timed per cell, by dimension (chosen for a full run in ~10 min)."""


COLUMNS = (
    Column("known", "known", "known", 2, {2: 4.0, 3: 8.0}, {2: None, 3: None},
           {2: 60, 3: 30}),
    Column("global2", "global ≤ 2 forces", "global", 2, {2: 10.0, 3: 25.0},
           {2: None, 3: None}, {2: 40, 3: 15}),
    Column("global3", "global ≤ 3 forces", "global", 3, {2: 30.0, 3: 70.0},
           {2: 60.0, 3: None}, {2: 20, 3: 8}),
    Column("paper2", "paper ≤ 2 forces", "paper", 2, {2: None, 3: None},
           {2: None, 3: None}, {2: 10, 3: 6}),
)
ANCHOR_RATIO_TARGET = 1.5
PAPER_RATIO_TARGET = 20.0
STREAM_RATIO_TARGET = 0.8
STREAMS = ((2, "held_pushed", 12), (3, "3d", 8))
"""(dim, sequence scenario, frames including the warm-up one)."""


@dataclass
class Cell:
    """One cell's timings (ms per frame, in frame order)."""

    wall: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)
    wanted: int = 0
    stopped: int = 0
    """Frames that reached ``--time-limit-ms`` (their answer says ``fallback``, or the
    search stopped early)."""
    stages: list[dict[str, float]] = field(default_factory=list)
    """The method's own split of each frame (``certificate.stage_ms``: grid, search,
    polish, count, fit), where it reports one."""

    @property
    def capped(self) -> bool:
        return len(self.wall) < self.wanted


def problem(case, points: np.ndarray, method: str, k_max: int, anchor: str,
            time_limit_ms: float | None = None) -> Problem:
    """The problem of one frame: the true positions for ``known``, else a 1 mm grid
    over 0–140 mm with at most ``k_max`` forces."""
    prob = problem_from_case(case, points, method=method, anchor=anchor, max_forces=k_max,
                             time_limit_ms=time_limit_ms)
    if method == "known":
        return prob
    return replace(prob, contacts=replace(prob.contacts, search_range_mm=SEARCH_RANGE_MM,
                                          grid_spacing_mm=GRID_MM))


def timed(fn: Callable[[], object]) -> tuple[float, float, object]:
    """Wall and CPU (this process) milliseconds of ``fn()``, and what it returned."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return (time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3, out


def frames_for(dim: int, k_max: int, count: int) -> tuple[list, list[np.ndarray]]:
    """``count`` cases (the first is the warm-up) and their noisy views, the same for
    every column and anchor that uses them."""
    family, k = FAMILIES[(dim, k_max)]
    cases = make_cases(SEED + 10 * dim + k_max, count, family=family, n_forces=k)
    rng = np.random.default_rng(SEED + 10 * dim + k_max)
    return cases, [c.noisy_points(SIGMA_MM, rng) for c in cases]


def run_cell(cases, views, col: Column, anchor: str, n: int, budget_s: float,
             time_limit_ms: float | None = None) -> Cell:
    """Time ``n`` frames (after one untimed warm-up), stopping once ``budget_s`` is spent."""
    cell = Cell(wanted=n)
    estimate(problem(cases[0], views[0], col.method, col.k_max, anchor, time_limit_ms))
    start = time.perf_counter()
    for case, pts in zip(cases[1:n + 1], views[1:n + 1], strict=True):
        wall, cpu, res = timed(lambda c=case, p=pts: estimate(
            problem(c, p, col.method, col.k_max, anchor, time_limit_ms)))
        cell.wall.append(wall)
        cell.cpu.append(cpu)
        stage = (res.certificate or {}).get("stage_ms")
        if stage:
            cell.stages.append({k: float(v) for k, v in stage.items()})
        cell.stopped += bool(time_limit_ms is not None and (
            res.fallback or wall > time_limit_ms))
        if time.perf_counter() - start > budget_s:
            break
    return cell


def run_stream(dim: int, scenario: str, n_frames: int) -> dict[str, list[float]]:
    """Per-frame wall and CPU ms of ``Tracker.push`` and of ``rodforce.estimate`` on the
    same frames of one simulated sequence (frame 0 of each untimed)."""
    seq = make_sequences(SEED + dim, 1, scenario, n_frames=n_frames)[0]
    points = seq.noisy_frames(np.random.default_rng(SEED + dim), sigma_mm=SIGMA_MM)
    settings = dict(contacts={"max_forces": 2, "min_forces": 0, "min_spacing_mm": 10.0,
                              "search_range_mm": SEARCH_RANGE_MM,
                              "grid_spacing_mm": GRID_MM},
                    friction={"coefficient": 0.3, "sliding": seq.sliding},
                    method="global")
    tracker = rodforce.Tracker(seq.ei_table, tracking={"window_frames": STREAM_WINDOW},
                               **settings)
    out: dict[str, list[float]] = {"single": [], "stream": [], "single_cpu": [],
                                   "stream_cpu": []}
    for i, p in enumerate(points):
        single = timed(lambda p=p: rodforce.estimate(p, seq.ei_table, **settings))
        stream = timed(lambda p=p, t=i / seq.fps: tracker.push(p, t_s=t))
        if i == 0:
            continue  # warm-up: imports, caches, and the stream's window of one
        out["single"].append(single[0])
        out["single_cpu"].append(single[1])
        out["stream"].append(stream[0])
        out["stream_cpu"].append(stream[1])
    return out


# -- the report ---------------------------------------------------------------------

def _verdict(value: float, target: float | None, at_least: bool = False) -> str:
    if target is None or not np.isfinite(value):
        return ""
    ok = value >= target if at_least else value <= target
    return "ok" if ok else "MISS"


def _cell_text(cell: Cell | None, col: Column, dim: int) -> str:
    if cell is None:
        return "not run"
    if not cell.wall:
        return "no frames"
    med, p95 = float(np.median(cell.wall)), float(np.percentile(cell.wall, 95))
    text = f"{med:.1f} / {p95:.1f} (n {len(cell.wall)}{', capped' if cell.capped else ''}"
    text += f", {cell.stopped} at the limit)" if cell.stopped else ")"
    goal = []
    mt, pt = col.median_target[dim], col.p95_target[dim]
    if mt is not None:
        goal.append(f"≤ {mt:g} {_verdict(med, mt)}")
    if pt is not None:
        goal.append(f"p95 ≤ {pt:g} {_verdict(p95, pt)}")
    return text + (f"; {', '.join(goal)}" if goal else "")


def _paired(a: Cell | None, b: Cell | None, cpu: bool = False) -> float:
    """median(a) ÷ median(b) on the frames both timed (the first frames of each)."""
    if a is None or b is None:
        return float("nan")
    x, y = (a.cpu, b.cpu) if cpu else (a.wall, b.wall)
    n = min(len(x), len(y))
    if n == 0:
        return float("nan")
    return float(np.median(x[:n]) / np.median(y[:n]))


def _ratio_text(r: float, target: float, at_least: bool = False) -> str:
    if not np.isfinite(r):
        return "–"
    return f"{r:.2f}× ({'≥' if at_least else '≤'} {target:g} {_verdict(r, target, at_least)})"


def report(cells: dict, streams: dict, args, columns: tuple[Column, ...]) -> list[str]:
    """The Markdown lines of the tables."""
    lines = ["# Speed: per-frame time of each method against issue 23's targets", ""]
    lines += [
        f"- in-process, one thread, `rodforce.solver.methods.estimate.estimate`; "
        f"532 nodes, {SIGMA_MM} mm white noise; search methods on a {GRID_MM:g} mm grid "
        f"over {SEARCH_RANGE_MM[0]:g}–{SEARCH_RANGE_MM[1]:g} mm; first frame of each cell "
        "untimed (warm-up)",
        "- frames (make_cases, seed 2718): 2D ≤ 2 `planar` with 2 true forces, 2D ≤ 3 "
        "`three_forces` (3), 3D ≤ 2 `3d` (2), 3D ≤ 3 `3d` with 3 forces in different "
        "planes (make_cases supports n_forces=3 for 3d); known and paper on the ≤ 2 frames",
        f"- a cell stops after {args.budget_s:g} s of frames ('capped': fewer than asked)",
    ]
    if args.time_limit_ms is not None:
        lines.append(f"- **every frame with time_limit_ms {args.time_limit_ms:g}** ('at the "
                     "limit': frames that reached it and fell back)")
    lines += [
        "",
        "## Wall time per frame: median / p95 (ms), target beside", "",
        "| frames | anchor | " + " | ".join(c.title for c in columns) + " |",
        "|---|---|" + "---|" * len(columns),
    ]
    for dim in args.dims:
        for anchor in args.anchors:
            lines.append(f"| {dim}D | {anchor} | " + " | ".join(
                _cell_text(cells.get((dim, anchor, c.key)), c, dim) for c in columns) + " |")
    lines += ["", "## CPU time per frame: median (ms, `time.process_time`)", "",
              "| frames | anchor | " + " | ".join(c.title for c in columns) + " |",
              "|---|---|" + "---|" * len(columns)]
    for dim in args.dims:
        for anchor in args.anchors:
            row = []
            for c in columns:
                cell = cells.get((dim, anchor, c.key))
                row.append(f"{np.median(cell.cpu):.1f}" if cell and cell.cpu else "–")
            lines.append(f"| {dim}D | {anchor} | " + " | ".join(row) + " |")
    if set(ANCHORS) <= set(args.anchors):
        lines += ["", "## known anchor ÷ free anchor (medians on the same frames; wall, "
                  f"CPU in brackets), target ≤ {ANCHOR_RATIO_TARGET:g}×", "",
                  "| frames | " + " | ".join(c.title for c in columns) + " |",
                  "|---|" + "---|" * len(columns)]
        for dim in args.dims:
            row = []
            for c in columns:
                k, f = cells.get((dim, "known", c.key)), cells.get((dim, "free", c.key))
                r, rc = _paired(k, f), _paired(k, f, cpu=True)
                row.append(_ratio_text(r, ANCHOR_RATIO_TARGET)
                           + (f" [{rc:.2f}×]" if np.isfinite(rc) else ""))
            lines.append(f"| {dim}D | " + " | ".join(row) + " |")
    keys = {c.key for c in columns}
    if {"paper2", "global2"} <= keys:
        lines += ["", "## paper ÷ global, ≤ 2 forces on the same frames (medians; wall, CPU "
                  f"in brackets), target ≥ {PAPER_RATIO_TARGET:g}×", "",
                  "| frames | anchor | paper ÷ global |", "|---|---|---|"]
        for dim in args.dims:
            for anchor in args.anchors:
                p, g = cells.get((dim, anchor, "paper2")), cells.get((dim, anchor, "global2"))
                r, rc = _paired(p, g), _paired(p, g, cpu=True)
                lines.append(f"| {dim}D | {anchor} | {_ratio_text(r, PAPER_RATIO_TARGET, True)}"
                             + (f" [{rc:.2f}×]" if np.isfinite(rc) else "") + " |")
    if streams:
        lines += ["", f"## stream ÷ single: `Tracker.push` (causal window of {STREAM_WINDOW}, "
                  "global ≤ 2 forces, free anchor) vs `rodforce.estimate` on the same frames, "
                  f"target ≤ {STREAM_RATIO_TARGET:g}×", "",
                  "| frames | sequence | single median / p95 (ms) | stream median / p95 (ms) "
                  "| stream ÷ single (wall) | CPU medians single / stream (ms) |",
                  "|---|---|---|---|---|---|"]
        for (dim, scenario), t in streams.items():
            s, st = np.array(t["single"]), np.array(t["stream"])
            r = float(np.median(st) / np.median(s)) if len(s) else float("nan")
            lines.append(
                f"| {dim}D | {scenario}, {len(s)} timed frames | {np.median(s):.1f} / "
                f"{np.percentile(s, 95):.1f} | {np.median(st):.1f} / {np.percentile(st, 95):.1f}"
                f" | {_ratio_text(r, STREAM_RATIO_TARGET)} | {np.median(t['single_cpu']):.1f}"
                f" / {np.median(t['stream_cpu']):.1f} |")
    lines += _stage_lines(cells, args, columns)
    return lines


def _stage_lines(cells: dict, args, columns: tuple[Column, ...]) -> list[str]:
    """Where a frame's time goes: median ms per stage of the methods that report them."""
    rows = []
    for dim in args.dims:
        for anchor in args.anchors:
            for c in columns:
                cell = cells.get((dim, anchor, c.key))
                if cell is None or not cell.stages:
                    continue
                names = list(cell.stages[0])
                med = {k: float(np.median([st.get(k, 0.0) for st in cell.stages]))
                       for k in names}
                rows.append(f"| {dim}D | {anchor} | {c.title} | " + ", ".join(
                    f"{k} {v:.1f}" for k, v in med.items()) + f" | {sum(med.values()):.1f} |")
    if not rows:
        return []
    return ["", "## Where the time goes: median wall ms per stage (`certificate.stage_ms`)",
            "", "| frames | anchor | method | stages | sum |", "|---|---|---|---|---|", *rows]


def baseline_lines(cells: dict, bases: list[dict], rev: str, args,
                   columns: tuple[Column, ...]) -> list[str]:
    """Now against the baseline revision on the same frames: median CPU ms and ratio.

    The baseline is timed before and after this code (``bases``, in that order), and the
    ratio taken against the mean of its two medians: a shared machine's speed drifts by
    up to 1.5× within minutes, and the two baseline figures show by how much it did."""
    lines = ["", f"## Against the baseline {rev} (same frames, same run): CPU medians "
             "now / baseline (ms; the baseline timed before and after), now ÷ the "
             "baseline's mean", "",
             "| frames | anchor | " + " | ".join(c.title for c in columns) + " |",
             "|---|---|" + "---|" * len(columns)]
    for dim in args.dims:
        for anchor in args.anchors:
            row = []
            for c in columns:
                now = cells.get((dim, anchor, c.key))
                was = [b["cells"].get(f"{dim}|{anchor}|{c.key}") for b in bases]
                if now is None or not now.cpu or any(w is None or not w["cpu"] for w in was):
                    row.append("–")
                    continue
                n = min([len(now.cpu)] + [len(w["cpu"]) for w in was])
                a = float(np.median(now.cpu[:n]))
                b = [float(np.median(w["cpu"][:n])) for w in was]
                shown = " & ".join(f"{v:.1f}" for v in b)
                row.append(f"{a:.1f} / ({shown}) = {a / float(np.mean(b)):.2f}×")
            lines.append(f"| {dim}D | {anchor} | " + " | ".join(row) + " |")
    return lines


def _as_json(cells: dict, streams: dict) -> dict:
    return {"cells": {f"{d}|{a}|{k}": {"wall": c.wall, "cpu": c.cpu, "wanted": c.wanted,
                                      "stopped": c.stopped}
                      for (d, a, k), c in cells.items()},
            "streams": {f"{d}|{sc}": t for (d, sc), t in streams.items()}}


def _parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"{QUICK_FRAMES} frames per cell, {STREAM_QUICK_FRAMES}-frame streams")
    ap.add_argument("--frames", type=int, default=None,
                    help="frames timed per cell (default: each cell's own count)")
    ap.add_argument("--budget-s", type=float, default=40.0,
                    help="stop a cell after this many seconds of frames (default 40)")
    ap.add_argument("--dims", default="2,3", help="comma list of 2, 3")
    ap.add_argument("--anchors", default="free,known", help="comma list of free, known")
    ap.add_argument("--columns", default=",".join(c.key for c in COLUMNS),
                    help="comma list of " + ", ".join(c.key for c in COLUMNS))
    ap.add_argument("--time-limit-ms", type=float, default=None,
                    help="each frame's time_limit_ms (default none: every frame runs to "
                         "its end); bounds a smoke run")
    ap.add_argument("--no-stream", action="store_true", help="skip stream ÷ single")
    ap.add_argument("--baseline", default=None, metavar="REV",
                    help="also time the code of git revision REV on the same frames, in "
                         "the same run (a temporary worktree), and report now ÷ baseline")
    ap.add_argument("--json", default=None, metavar="PATH", help=argparse.SUPPRESS)
    ap.add_argument("--save", default=None, metavar="PATH",
                    help="also write the tables, with the machine and versions, to PATH "
                         "(e.g. benchmarks/results/speed.md)")
    args = ap.parse_args(argv)
    args.dims = [int(d) for d in args.dims.split(",")]
    args.anchors = args.anchors.split(",")
    known_cols = {c.key for c in COLUMNS}
    args.columns = args.columns.split(",")
    bad = [d for d in args.dims if d not in DIMS] + [a for a in args.anchors
                                                     if a not in ANCHORS]
    bad += [c for c in args.columns if c not in known_cols]
    if bad:
        ap.error(f"unknown: {', '.join(map(str, bad))}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    bases: list[dict] = []
    base_rev, child = None, []
    if args.baseline:
        raw = list(sys.argv[1:] if argv is None else argv)
        child = [a for i, a in enumerate(raw) if a not in ("--baseline", "--save")
                 and (i == 0 or raw[i - 1] not in ("--baseline", "--save"))]
        base_rev = revision(args.baseline)
        print(f"timing the baseline {base_rev} first", file=sys.stderr, flush=True)
        with checkout(args.baseline) as pkg:
            bases.append(run_child(pkg, Path(__file__).resolve(), child))
    load_methods()
    columns = tuple(c for c in COLUMNS if c.key in args.columns
                    and (c.method in METHODS or c.method == "known"))
    t0 = time.perf_counter()
    cells: dict[tuple[int, str, str], Cell] = {}
    for dim in args.dims:
        for k_max in (2, 3):
            cols = [c for c in columns if c.k_max == k_max]
            if not cols:
                continue
            counts = {c.key: QUICK_FRAMES if args.quick else (args.frames or c.frames[dim])
                      for c in cols}
            cases, views = frames_for(dim, k_max, max(counts.values()) + 1)
            for anchor in args.anchors:
                for c in cols:
                    cells[(dim, anchor, c.key)] = run_cell(
                        cases, views, c, anchor, counts[c.key], args.budget_s,
                        args.time_limit_ms)
                    print(f"[{time.perf_counter() - t0:6.0f} s] {dim}D {anchor:5s} {c.key}: "
                          f"{_cell_text(cells[(dim, anchor, c.key)], c, dim)}",
                          file=sys.stderr, flush=True)
    streams = {}
    if not args.no_stream:
        for dim, scenario, n in STREAMS:
            if dim in args.dims:
                streams[(dim, scenario)] = run_stream(
                    dim, scenario, STREAM_QUICK_FRAMES if args.quick else n)
    if args.json:
        Path(args.json).write_text(json.dumps(_as_json(cells, streams)))
        return 0
    if args.baseline:
        print(f"timing the baseline {base_rev} again", file=sys.stderr, flush=True)
        with checkout(args.baseline) as pkg:
            bases.append(run_child(pkg, Path(__file__).resolve(), child))
    lines = report(cells, streams, args, columns)
    if bases:
        lines += baseline_lines(cells, bases, base_rev, args, columns)
    lines += ["", f"Wall time of the run: {time.perf_counter() - t0:.0f} s."]
    print("\n".join(lines))
    if args.save:
        shown = " ".join(["python benchmarks/speed.py", *(sys.argv[1:] if argv is None
                                                          else argv)])
        saved = lines[:1] + [""] + environment_lines(shown) + lines[1:]
        Path(args.save).write_text("\n".join(saved) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
