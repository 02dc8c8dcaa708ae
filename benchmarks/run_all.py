"""Run every benchmark and record its output under ``benchmarks/results/`` (``make bench``).

Usage::

    python benchmarks/run_all.py [--results DIR] [--only accuracy,speed] [--list]

Each benchmark runs as its own process (single-threaded BLAS, repository root on
``PYTHONPATH``); its stdout goes to ``<results>/<name>.md`` under a header with the date,
machine, Python / numpy / cvxpy versions and the exact command. Markdown output is kept
as it is, plain text is fenced; stderr is appended when the script failed. Scripts that
do not exist yet are skipped (and listed as skipped in ``<results>/index.md``). The exit
status is 1 if any benchmark that exists failed.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

ROOT = Path(__file__).resolve().parents[1]
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")
VERSIONS = ("numpy", "scipy", "cvxpy", "clarabel", "matplotlib")


def _benchmarks(results: Path) -> list[tuple[str, str, list[str]]]:
    """(name, script relative to benchmarks/, arguments), in run order."""
    out = os.path.relpath(results, ROOT) if results.is_relative_to(ROOT) else str(results)
    return [
        ("accuracy", "accuracy.py", ["--quick", "--method", "all", "--out", out]),
        ("speed", "speed.py", []),
        ("speed_convex", "speed_convex.py", []),
        ("speed_global", "speed_global.py", []),
        ("detectability", "detectability.py", ["--frames", "4"]),
        ("solvers", "solvers.py", ["--quick"]),
        ("latency", "latency.py", ["--quick"]),
        ("sequence", "sequence.py", ["--per-scenario", "1"]),
        ("sequence_deadline", "sequence_deadline.py", ["--sequences", "1"]),
        ("stream_memory", "stream_memory.py", ["--quick"]),
        ("extreme", "extreme.py", ["--cases", "4"]),
        ("error_model", "error_model.py", ["--quick"]),
        ("reanalyze", "reanalyze.py", []),
    ]


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git_revision() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                             capture_output=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=ROOT, text=True, capture_output=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (rev or "unknown") + (" (with uncommitted changes)" if dirty.strip() else "")


def _version(pkg: str) -> str:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "not installed"


def environment_lines(command: str, env: dict[str, str] | None = None) -> list[str]:
    """Markdown bullet lines: date, machine, versions, git revision and ``command``.

    ``env`` is the environment the command ran with (default: this process's).
    Versions are read from package metadata, so nothing heavy (cvxpy) is imported.
    """
    env = os.environ if env is None else env
    now = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
    threads = ", ".join(f"{v}={env.get(v, 'unset')}" for v in THREAD_VARS)
    return [
        f"- date: {now}",
        f"- command: `{command}`",
        f"- machine: {_cpu_model()}, {os.cpu_count()} logical cores, "
        f"{platform.system()} {platform.release()} ({platform.machine()})",
        f"- python {platform.python_version()}; "
        + ", ".join(f"{p} {_version(p)}" for p in VERSIONS),
        f"- threads: {threads}; git: {_git_revision()}",
    ]


def _is_markdown(text: str) -> bool:
    first = next((ln for ln in text.splitlines() if ln.strip()), "")
    return first.lstrip().startswith(("#", "|"))


def run_one(name: str, script: Path, args: list[str], results: Path,
            timeout_s: float) -> tuple[str, float]:
    """Run one benchmark, write ``results/<name>.md``; returns (status, wall seconds)."""
    rel = script.relative_to(ROOT)
    cmd = [sys.executable, str(rel), *args]
    shown = " ".join(["python", str(rel), *args])
    env = dict(os.environ)
    env.update({v: "1" for v in THREAD_VARS})
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.setdefault("MPLBACKEND", "Agg")
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=ROOT, env=env, text=True, capture_output=True,
                              timeout=timeout_s)
        out, err, code = proc.stdout, proc.stderr, proc.returncode
        status = "ok" if code == 0 else f"failed (exit {code})"
    except subprocess.TimeoutExpired as exc:
        out = exc.stdout if isinstance(exc.stdout, str) else (exc.stdout or b"").decode()
        err = exc.stderr if isinstance(exc.stderr, str) else (exc.stderr or b"").decode()
        status = f"failed (timeout after {timeout_s:.0f} s)"
    wall = time.perf_counter() - t0
    # Keep the script's own title first when it writes Markdown; the record goes below it.
    body_lines = out.splitlines()
    title = f"# benchmark: {name}"
    if _is_markdown(out) and body_lines and body_lines[0].startswith("# "):
        title, body_lines = body_lines[0], body_lines[1:]
    lines = [title, ""]
    if any(ln.startswith("- date:") for ln in body_lines[:12]):
        # the script records its own environment; add only what run_all knows
        lines += [f"- recorded by `benchmarks/run_all.py`: {status}, wall time {wall:.1f} s"]
    else:
        lines += ["Recorded by `benchmarks/run_all.py`:", ""]
        lines += environment_lines(shown, env)
        lines += [f"- status: {status}; wall time {wall:.1f} s", ""]
    body = "\n".join(body_lines).strip("\n")
    if _is_markdown(out):
        lines.append(body)
    else:
        lines += ["```text", body, "```"]
    if status != "ok" and err.strip():
        tail = "\n".join(err.strip().splitlines()[-60:])
        lines += ["", "## stderr (last lines)", "", "```text", tail, "```"]
    (results / f"{name}.md").write_text("\n".join(lines) + "\n")
    return status, wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--only", default=None, help="comma list of benchmark names")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per benchmark")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    args = ap.parse_args(argv)
    results = Path(args.results).resolve()
    benches = _benchmarks(results)
    if args.list:
        for name, script, extra in benches:
            there = (ROOT / "benchmarks" / script).exists()
            print(f"{name:14s} benchmarks/{script} {' '.join(extra)}"
                  f"{'' if there else '  (missing: skipped)'}")
        return 0
    if args.only:
        keep = set(args.only.split(","))
        unknown = keep - {b[0] for b in benches}
        if unknown:
            print(f"error: --only: unknown {', '.join(sorted(unknown))}", file=sys.stderr)
            return 2
        benches = [b for b in benches if b[0] in keep]
    results.mkdir(parents=True, exist_ok=True)
    rows, failed = [], False
    for name, script, extra in benches:
        path = ROOT / "benchmarks" / script
        if not path.exists():
            print(f"[skip] {name}: benchmarks/{script} does not exist yet", flush=True)
            rows.append((name, script, "skipped (script missing)", 0.0))
            continue
        print(f"[run ] {name}: benchmarks/{script} {' '.join(extra)}", flush=True)
        status, wall = run_one(name, path, extra, results, args.timeout)
        failed |= status != "ok"
        print(f"[{'done' if status == 'ok' else 'FAIL'}] {name}: {status}, {wall:.1f} s "
              f"-> {results / (name + '.md')}", flush=True)
        rows.append((name, script, status, wall))
    index = ["# rodforce benchmark results", ""]
    index += environment_lines(
        " ".join(["python benchmarks/run_all.py", *(sys.argv[1:] if argv is None else argv)]))
    index += ["", "| benchmark | script | status | wall time (s) | record |",
              "|---|---|---|---|---|"]
    for name, script, status, wall in rows:
        rec = f"[{name}.md]({name}.md)" if not status.startswith("skipped") else "–"
        index.append(f"| {name} | benchmarks/{script} | {status} | {wall:.1f} | {rec} |")
    if not args.only:
        (results / "index.md").write_text("\n".join(index) + "\n")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
