"""Accuracy benchmark: the paper's Table I per method on the same simulated frames.

Usage::

    python benchmarks/accuracy.py --method known
    python benchmarks/accuracy.py --method all --family planar,3d --noise 0,0.1,corr0.1
    python benchmarks/accuracy.py --quick --method all --out benchmarks/results

Frames come from the independent nonlinear simulator (:mod:`rodforce.solver.evaluation.synthetic`);
each
(family, noise tier, frame) is one noisy view of a case, and every method sees exactly
that view. Noise tiers: ``0``, ``0.05``, ``0.1``, ``0.25`` (mm, iid Gaussian per
coordinate) and ``corr0.1`` (a smooth error of 0.1 mm amplitude normal to the curve,
as segmentation bias gives). The Markdown report goes to stdout (and
``--out/accuracy.md``), progress and method errors to stderr; a method that raises is
counted as failed on that frame and left out of the error statistics, it does not stop
the run.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
import zlib  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rodforce.solver.methods.estimate as _estimate  # noqa: E402
from benchmarks.run_all import environment_lines  # noqa: E402
from rodforce.solver.evaluation.runs import run_case  # noqa: E402
from rodforce.solver.evaluation.scoring import FrameScore, Summary, format_table  # noqa: E402
from rodforce.solver.evaluation.synthetic import FAMILIES, make_cases  # noqa: E402
from rodforce.solver.methods.estimate import METHODS  # noqa: E402

ALL_METHODS = ("known", "paper", "convex", "global")
ALL_TIERS = ("0", "0.05", "0.1", "0.25", "corr0.1")
# --quick: every family and tier, few frames; the deadline guarantees the wall time even
# if a method gets slower (frames are interleaved, so a cut thins all cells evenly).
QUICK_FRAMES = 3
QUICK_DEADLINE_S = 130.0
QUICK_FRAME_TIMEOUT_S = 20.0
LARGE_MN = 50.0


@dataclass(frozen=True)
class Tier:
    """A noise tier: iid Gaussian of std ``sigma_mm`` per coordinate, or correlated."""

    label: str
    sigma_mm: float
    correlated: bool = False

    @classmethod
    def parse(cls, text: str) -> Tier:
        t = text.strip()
        corr = t.startswith("corr")
        try:
            sigma = float(t[4:] if corr else t)
        except ValueError:
            raise ValueError(f"--noise: {t!r} is neither a sigma in mm nor corrSIGMA") from None
        if sigma < 0:
            raise ValueError(f"--noise: sigma must be >= 0, got {t!r}")
        return cls(f"corr{sigma:g}" if corr else f"{sigma:g}", sigma, corr)

    def points(self, case, rng: np.random.Generator) -> np.ndarray:
        if self.sigma_mm == 0:
            return case.sim.points_mm
        if self.correlated:
            return case.correlated_noisy_points(self.sigma_mm, rng)
        return case.noisy_points(self.sigma_mm, rng)


@dataclass
class Cell:
    """One method on one (family, tier): scores of the frames it solved, and failures."""

    summary: Summary = field(default_factory=Summary)
    frame_ids: list[int] = field(default_factory=list)
    errors: list[tuple[int, str]] = field(default_factory=list)


Results = dict[tuple[str, str], dict[str, Cell]]


METHOD_MODULES = ("rodforce.solver.methods.convex", "rodforce.solver.methods.paper",
                  "rodforce.solver.methods.global_search", "rodforce.solver.search.miqp")


def load_methods_safely() -> dict[str, str]:
    """Register every method that imports; returns ``{module: error}`` for those that do not.

    A method module being edited may fail to import. ``estimate()`` calls
    ``load_methods()`` on every frame, so one broken module would make every estimate
    raise, ``known`` included; in that case this process keeps what did register and
    stops re-importing (the failure is reported, the other methods still run).
    """
    try:
        _estimate.load_methods()
        return {}
    except Exception:  # find out which module, below
        pass
    errors = {}
    for mod in METHOD_MODULES:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                errors[mod] = f"{type(exc).__name__}: {exc}"
        except Exception as exc:
            errors[mod] = f"{type(exc).__name__}: {exc}"
    _estimate.load_methods = lambda: None
    return errors


class FrameTimeout(BaseException):
    """A method ran past ``--frame-timeout`` (a BaseException, so that a method's own
    ``except Exception`` cannot swallow it)."""


def _alarm(signum, frame):
    raise FrameTimeout("frame time limit exceeded")


def family_seed(seed: int, family: str) -> int:
    """Case seed of a family: families draw different loads (not one load set reused)."""
    return (seed + zlib.crc32(family.encode())) % 2**32


def noise_rng(seed: int, family: str, tier: Tier, index: int) -> np.random.Generator:
    """The noise generator of frame ``index`` of ``family`` in ``tier``."""
    # Keyed by (family, tier, frame), not by run order: the noisy view of a frame is the
    # same whatever subset of families, tiers or methods is run.
    return np.random.default_rng([seed, zlib.crc32(family.encode()),
                                  zlib.crc32(tier.label.encode()), index])


def _solve_frame(case, pts, method: str, anchor: str, timeout_s: float | None):
    use_alarm = (timeout_s is not None and hasattr(signal, "setitimer")
                 and threading.current_thread() is threading.main_thread())
    if use_alarm:
        old = signal.signal(signal.SIGALRM, _alarm)
        signal.setitimer(signal.ITIMER_REAL, timeout_s)
    try:
        return run_case(case, pts, method=method, anchor=anchor)[1]
    finally:
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)


def run(
    methods: list[str],
    families: list[str],
    tiers: list[Tier],
    frames: int,
    seed: int,
    anchor: str = "free",
    deadline_s: float | None = None,
    frame_timeout_s: float | None = None,
    log=sys.stderr,
) -> tuple[Results, bool]:
    """Run every method on every (family, tier, frame); returns (results, truncated).

    Frames are visited frame index first, so that ``deadline_s`` (wall seconds from the
    start; no new frame starts after it) leaves every cell with about the same count.
    """
    t0 = time.perf_counter()
    cases = {fam: make_cases(family_seed(seed, fam), frames, family=fam) for fam in families}
    results: Results = {(f, t.label): {m: Cell() for m in methods} for f in families for t in tiers}
    truncated = False
    for i in range(frames):
        for fam in families:
            for tier in tiers:
                if deadline_s is not None and time.perf_counter() - t0 > deadline_s:
                    truncated = True
                    continue
                case = cases[fam][i]
                pts = tier.points(case, noise_rng(seed, fam, tier, i))
                for m in methods:
                    cell = results[(fam, tier.label)][m]
                    try:
                        score = _solve_frame(case, pts, m, anchor, frame_timeout_s)
                    except (Exception, FrameTimeout) as exc:  # reported, not fatal
                        msg = f"{type(exc).__name__}: {exc}"
                        cell.errors.append((i, msg))
                        print(f"  {fam} noise={tier.label} frame {i} {m}: {msg}", file=log)
                        continue
                    cell.summary.add(score)
                    cell.frame_ids.append(i)
        print(f"frame {i + 1}/{frames} done, {time.perf_counter() - t0:.0f} s", file=log)
    return results, truncated


def pooled(results: Results, tier: str, method: str, families: list[str]) -> Cell:
    """One cell pooling ``method``'s frames over ``families`` at ``tier``."""
    out = Cell()
    for fam in families:
        c = results[(fam, tier)][method]
        out.summary.frames.extend(c.summary.frames)
        out.errors.extend(c.errors)
    return out


def _fmt(v: float, digits: int = 2) -> str:
    return "–" if not np.isfinite(v) else f"{v:.{digits}f}"


def _coverage(s: Summary, which: str) -> str:
    """Percentage of matched true forces inside their 95 % interval on the frames whose
    count is right; – when the method gives no such interval (``known`` positions)."""
    hit, total = s.coverage(which)
    return _fmt(100.0 * hit / total, 1) if total else "–"


def headline_table(cells: dict[str, Cell]) -> str:
    """Markdown: one row per method, the compact numbers of the paper's Table I."""
    lines = [
        "| method | rel. error ≥ 50 mN (%) | rel. error all (%) | mean abs. error (mN) | "
        "mean position error (mm) | count right (%) | magnitude 95 % covers (%) | "
        "s 95 % covers (%) | median ms/frame | frames | failed |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m, cell in cells.items():
        s = cell.summary
        if not s.frames:
            lines.append(f"| {m} | " + " | ".join(["–"] * 8) + f" | 0 | {len(cell.errors)} |")
            continue
        times = [f.time_ms for f in s.frames]
        lines.append(
            f"| {m} | {_fmt(s.mean_relative_pct(LARGE_MN))} | {_fmt(s.mean_relative_pct())} | "
            f"{_fmt(s.mean_magnitude_error())} | {_fmt(s.mean_position_error())} | "
            f"{_fmt(100 * s.count_right_rate, 0)} | {_coverage(s, 'magnitude')} | "
            f"{_coverage(s, 'position')} | {_fmt(float(np.median(times)), 1)} | "
            f"{len(s.frames)} | {len(cell.errors)} |"
        )
    return "\n".join(lines)


def matrix_table(results: Results, families, tiers, methods, metric, title: str) -> str:
    """Markdown: rows (family, method), columns tiers, one metric per cell."""
    lines = [f"**{title}**", "", "| family | method | " + " | ".join(tiers) + " |",
             "|---|---|" + "---|" * len(tiers)]
    for fam in families:
        for m in methods:
            sums = [results[(fam, t)][m].summary for t in tiers]
            vals = [metric(sm) if sm.frames else np.nan for sm in sums]
            lines.append(f"| {fam} | {m} | " + " | ".join(_fmt(v, 1) for v in vals) + " |")
    return "\n".join(lines)


def report(results: Results, methods, families, tiers, args, argv, elapsed_s, truncated,
           missing, figures, import_errors=None) -> str:
    lines = ["# rodforce accuracy benchmark", ""]
    lines += environment_lines(f"python benchmarks/accuracy.py {' '.join(argv)}")
    lines += [
        f"- frames per (family, tier): {args.frames}, seed {args.seed}, anchor {args.anchor}; "
        f"families: {', '.join(families)}; noise tiers (mm): {', '.join(tiers)}",
        f"- methods: {', '.join(methods) or 'none'}"
        + (f"; not registered (skipped): {', '.join(missing)}" if missing else ""),
        *[f"- **{mod} failed to import** ({err}); its method is not run"
          for mod, err in (import_errors or {}).items()],
        f"- wall time {elapsed_s:.1f} s"
        + ("; **deadline reached: some cells have fewer frames**" if truncated else ""),
        "",
        "Errors are per true force; an estimate is matched to a true force by position. "
        "A missed force counts its whole magnitude as error (relative 100 %) and has no "
        "position error; count right = the estimated number of forces equals the true one. "
        "Time is wall time per frame (model build + solve). A frame on which a method "
        "raised is counted under *failed* and left out of that method's errors. "
        "*95 % covers*: the share of true forces inside the matched estimate's 95 % "
        "interval of magnitude or position, on the frames whose count is right.",
        "",
        "## Headline: all families pooled, per noise tier",
        "",
    ]
    for t in tiers:
        lines += [f"### noise {t}" + ("" if t.startswith("corr") else " mm"), ""]
        lines += [headline_table({m: pooled(results, t, m, families) for m in methods}), ""]
    lines += ["## By family", ""]
    lines += [matrix_table(results, families, tiers, methods,
                           lambda s: s.mean_relative_pct(LARGE_MN),
                           "mean relative magnitude error of forces ≥ 50 mN (%)"), ""]
    lines += [matrix_table(results, families, tiers, methods, Summary.mean_position_error,
                           "mean position error (mm)"), ""]
    lines += [matrix_table(results, families, tiers, methods,
                           lambda s: 100 * s.count_right_rate,
                           "count right (%)"), ""]
    if figures:
        lines += ["## Figures", ""] + [f"![{Path(f).stem}]({Path(f).name})" for f in figures]
        lines.append("")
    for (fam, t), cells in results.items():
        unit = "" if t.startswith("corr") else " mm"
        lines += [f"## Table I: family {fam}, noise {t}{unit}", ""]
        solved = {m: c.summary for m, c in cells.items() if c.summary.frames}
        lines.append(format_table(solved))
        lines += [f"- {m}: no solved frame" for m in cells if m not in solved]
        errs = [(m, i, e) for m, c in cells.items() for i, e in c.errors]
        for m, i, e in errs:
            lines.append(f"- {m} failed on frame {i}: {e}")
        if errs:
            lines.append("")
    return "\n".join(lines)


def _score_dict(s: FrameScore) -> dict:
    def arr(a):
        return [None if not np.isfinite(v) else float(v) for v in np.asarray(a, float)]

    return {"n_true": s.n_true, "n_est": s.n_est, "time_ms": float(s.time_ms),
            "true_magnitude": arr(s.true_magnitude), "magnitude_error": arr(s.magnitude_error),
            "relative_error_pct": arr(s.relative_error_pct),
            "position_error": arr(s.position_error), "normal_error": arr(s.normal_error),
            "tangential_error": arr(s.tangential_error)}


def raw_records(results: Results) -> list[dict]:
    """JSON-able per-frame records (for re-plotting without re-running)."""
    out = []
    for (fam, t), cells in results.items():
        for m, c in cells.items():
            for i, s in zip(c.frame_ids, c.summary.frames, strict=True):
                out.append({"family": fam, "tier": t, "method": m, "frame": i, **_score_dict(s)})
            for i, e in c.errors:
                out.append({"family": fam, "tier": t, "method": m, "frame": i, "error": e})
    return out


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="known",
                    help="known|paper|convex|global, a comma list, or 'all'")
    ap.add_argument("--family", default=None,
                    help=f"comma list of {','.join(FAMILIES)} or 'all' (default all)")
    ap.add_argument("--noise", default=None,
                    help="comma list of tiers: sigma in mm or corrSIGMA, or 'all' "
                    f"(default all: {','.join(ALL_TIERS)})")
    ap.add_argument("--frames", type=int, default=None,
                    help=f"frames per (family, tier); default 40, --quick {QUICK_FRAMES}")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--anchor", default="free", choices=("free", "known"))
    ap.add_argument("--quick", action="store_true",
                    help=f"{QUICK_FRAMES} frames per cell, every family and tier, "
                    f"{QUICK_DEADLINE_S:.0f} s deadline (< 3 min)")
    ap.add_argument("--deadline", type=float, default=None,
                    help="start no new frame after this many seconds")
    ap.add_argument("--frame-timeout", type=float, default=None,
                    help="seconds per method and frame before it counts as failed")
    ap.add_argument("--out", default=None, help="directory for accuracy.md, .json and figures")
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args(argv)
    if args.frames is None:
        args.frames = QUICK_FRAMES if args.quick else 40
    if args.quick:
        args.deadline = QUICK_DEADLINE_S if args.deadline is None else args.deadline
        if args.frame_timeout is None:
            args.frame_timeout = QUICK_FRAME_TIMEOUT_S
    if args.frames < 1:
        ap.error("--frames: must be >= 1")
    return args


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    t0 = time.perf_counter()
    import_errors = load_methods_safely()
    for mod, err in import_errors.items():
        print(f"method module {mod} failed to import: {err}", file=sys.stderr)
    wanted = list(ALL_METHODS) if args.method == "all" else args.method.split(",")
    methods = [m for m in wanted if m in METHODS]
    missing = [m for m in wanted if m not in METHODS]
    families = (list(FAMILIES) if args.family in (None, "all") else args.family.split(","))
    bad = [f for f in families if f not in FAMILIES]
    if bad:
        print(f"error: --family: unknown {', '.join(bad)} (choose from {FAMILIES})",
              file=sys.stderr)
        return 2
    try:
        tiers = [Tier.parse(t) for t in
                 (ALL_TIERS if args.noise in (None, "all") else args.noise.split(","))]
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for m in missing:
        print(f"method {m!r} is not registered; skipped", file=sys.stderr)
    results, truncated = run(methods, families, tiers, args.frames, args.seed, args.anchor,
                             args.deadline, args.frame_timeout)
    labels = [t.label for t in tiers]
    figures: list[str] = []
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        records = raw_records(results)
        (out / "accuracy.json").write_text(json.dumps(records))
        if not args.no_plots and methods:
            from benchmarks.plots import accuracy_figures

            figures = accuracy_figures(records, methods, families, labels, out)
    text = report(results, methods, families, labels, args, argv, time.perf_counter() - t0,
                  truncated, missing, figures, import_errors)
    print(text)
    if args.out:
        (Path(args.out) / "accuracy.md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
