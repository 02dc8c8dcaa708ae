"""``rodforce reanalyze`` on this machine: frames/s with 1 and 2 Dask workers, the engine's
overhead per task, and how exactly chunked long recordings join.

Usage::

    python benchmarks/reanalyze.py [--recordings 8] [--frames 8] [--window 4]
                                   [--chunk-frames 64] [--quick]

1. Scaling: ``--recordings`` synthetic recordings (scenarios in turn, ``--frames``
   frames each, centred window ``--window``) solved by :func:`rodforce.reanalyze` on a
   ``LocalCluster`` of 1 and of 2 single-threaded worker processes (each warmed up on a
   short recording first). frames/s is over the solve phase (submission of the first
   task to the last recording written); the cluster's start is reported apart.
2. Overhead: per task, the wall time the workers were not inside a task
   (``workers × solve wall − Σ task time``, / tasks) against the mean task time; and a
   no-op task's round trip through the scheduler (sequential and 200 at once).
3. Chunking: one ``--chunk-frames``-frame recording solved whole and in chunks of a
   quarter of it with several ``--chunk-context`` values; frames whose rows differ, the
   largest relative difference of s and magnitude, and force count / track id mismatches.

Output is Markdown (``benchmarks/run_all.py`` records it).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks.machine import parallelism  # noqa: E402

SCENARIOS = ("held_pushed", "advancing", "appearing", "withdrawing")
TARGET_RATIO = 1.8


def _recordings(folder: Path, count: int, n_frames: int, window: int, seed: int) -> int:
    from rodforce.solver.evaluation.sequences import make_sequences

    folder.mkdir(parents=True, exist_ok=True)
    total = 0
    for j in range(count):
        scen = SCENARIOS[j % len(SCENARIOS)]
        seq = make_sequences(seed + j, 1, scen, n_frames=n_frames)[0]
        req = seq.to_request(seq.noisy_frames(np.random.default_rng(seed + j)),
                             tracking={"window_frames": window})
        (folder / f"{scen}_{j:03d}.json").write_text(json.dumps(req))
        total += n_frames
    return total


def _noop(x: int) -> int:
    return x


def _solve_file(path: str) -> float:
    """A recording solved as a reanalyze task is, in this process: its wall time (s)."""
    from rodforce.app import reanalyze as ra
    from rodforce.app.settings import Settings

    t = time.perf_counter()
    ra.run_task(ra.Task(Path(path).stem, "sequence", json.loads(Path(path).read_text()),
                        Settings.from_env(workers=1)))
    return time.perf_counter() - t


def plain(inputs: Path, warm: Path, workers: int) -> float:
    """The control without Dask: the same recordings on ``workers`` plain processes
    (spawned, warmed up first): frames/s."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    files = sorted(str(p) for p in inputs.glob("*.json"))
    frames = sum(len(json.loads(Path(f).read_text())["frames"]) for f in files)
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        list(pool.map(_solve_file, sorted(str(p) for p in warm.glob("*.json"))))
        t = time.perf_counter()
        list(pool.map(_solve_file, files))
        return frames / (time.perf_counter() - t)


def _cluster(n: int):
    from distributed import Client, LocalCluster

    from rodforce.app.reanalyze import BLAS_ENV

    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR,
                           env=dict(BLAS_ENV))
    client = Client(cluster)
    return cluster, client, time.perf_counter() - t0


def scaling(inputs: Path, warm: Path, tmp: Path, workers: int) -> dict:
    """One LocalCluster of ``workers`` processes: warm-up, the timed run, no-op trips."""
    import rodforce
    from rodforce.app.reanalyze import worker_info

    cluster, client, start_s = _cluster(workers)
    try:
        t0 = time.perf_counter()
        client.run(worker_info)
        rodforce.reanalyze(warm, tmp / f"warm{workers}", client=client, progress=False)
        warm_s = time.perf_counter() - t0
        s = rodforce.reanalyze(inputs, tmp / f"run{workers}", client=client, progress=False)
        assert s.exit_code == 0, s
        trips = []
        for i in range(30):
            t = time.perf_counter()
            client.submit(_noop, i, pure=False).result()
            trips.append(time.perf_counter() - t)
        t = time.perf_counter()
        client.gather([client.submit(_noop, i, pure=False) for i in range(200)])
        burst = (time.perf_counter() - t) / 200
    finally:
        client.close()
        cluster.close()
    idle = (s.solve_wall_s * workers - s.worker_busy_s) / s.tasks
    return {"workers": workers, "start_s": start_s, "warm_s": warm_s, "frames": s.frames,
            "tasks": s.tasks, "wall_s": s.solve_wall_s, "fps": s.frames_per_s,
            "task_s": s.worker_busy_s / s.tasks, "idle_s": idle,
            "trip_ms": statistics.median(trips) * 1e3, "burst_ms": burst * 1e3}


def chunking(folder: Path, tmp: Path, n_frames: int, contexts: list[int]) -> list[dict]:
    """One long recording whole and chunked: how far the joined rows are from whole's."""
    import rodforce
    from rodforce.app.reanalyze import read_table

    _recordings(folder, 1, n_frames, 8, seed=900)
    cluster, client, _ = _cluster(2)
    try:
        whole_out = tmp / "whole"
        t = time.perf_counter()
        sw = rodforce.reanalyze(folder, whole_out, client=client, chunk_frames=0,
                                progress=False)
        whole_wall = time.perf_counter() - t
        whole = _by_frame(read_table(whole_out, "forces").to_pylist())
        rows = []
        for ctx in contexts:
            out = tmp / f"chunked{ctx}"
            t = time.perf_counter()
            s = rodforce.reanalyze(folder, out, client=client, chunk_frames=n_frames // 4,
                                   chunk_context=ctx, progress=False)
            wall = time.perf_counter() - t
            got = _by_frame(read_table(out, "forces").to_pylist())
            rows.append({"context": ctx, "tasks": s.tasks, "wall_s": wall,
                         "busy_s": s.worker_busy_s, **_compare(whole, got)})
        rows.insert(0, {"context": "(whole)", "tasks": sw.tasks, "wall_s": whole_wall,
                        "busy_s": sw.worker_busy_s, "differing": 0, "count": 0, "tracks": 0,
                        "rel": 0.0})
    finally:
        client.close()
        cluster.close()
    return rows


def _by_frame(rows: list[dict]) -> dict[int, list[dict]]:
    out: dict[int, list[dict]] = {}
    for r in sorted(rows, key=lambda r: (r["frame_index"], r["force_index"])):
        out.setdefault(r["frame_index"], []).append(r)
    return out


def _compare(a: dict[int, list[dict]], b: dict[int, list[dict]]) -> dict:
    differing = count = tracks = 0
    rel = 0.0
    for i in sorted(set(a) | set(b)):
        fa, fb = a.get(i, []), b.get(i, [])
        keys = ("s_mm", "magnitude_mN", "normal_mN", "tangential_mN", "ci95_hi_mN")
        if [[r[k] for k in keys + ("track_id",)] for r in fa] != \
                [[r[k] for k in keys + ("track_id",)] for r in fb]:
            differing += 1
        if len(fa) != len(fb):
            count += 1
            continue
        tracks += any(x["track_id"] != y["track_id"] for x, y in zip(fa, fb, strict=True))
        for x, y in zip(fa, fb, strict=True):
            for k in ("s_mm", "magnitude_mN"):
                rel = max(rel, abs(x[k] - y[k]) / max(abs(y[k]), 1e-9))
    return {"differing": differing, "count": count, "tracks": tracks, "rel": rel}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", type=int, default=8)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--window", type=int, default=4)
    ap.add_argument("--chunk-frames", type=int, default=64,
                    help="frames of the chunking test's recording (0: skip that part)")
    ap.add_argument("--quick", action="store_true", help="4 recordings, no chunking part")
    args = ap.parse_args(argv)
    if args.quick:
        args.recordings, args.chunk_frames = 4, 0
    print("# benchmark: reanalyze (Dask LocalCluster)\n")
    print(f"- machine: {platform.processor() or platform.machine()}, {os.cpu_count()} "
          f"logical cores, python {platform.python_version()}")
    from importlib.metadata import version

    print(f"- dask {version('dask')}, distributed {version('distributed')}, pyarrow "
          f"{version('pyarrow')}; one BLAS thread per worker process")
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        t = time.perf_counter()
        n = _recordings(tmp / "in", args.recordings, args.frames, args.window, seed=100)
        _recordings(tmp / "warm", 2, 2, 2, seed=500)
        print(f"- workload: {args.recordings} recordings x {args.frames} frames = {n} frames, "
              f"centred window {args.window} (generated in {time.perf_counter() - t:.1f} s)\n")
        load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        burn0 = parallelism()
        res = [scaling(tmp / "in", tmp / "warm", tmp, w) for w in (1, 2)]
        control = [plain(tmp / "in", tmp / "warm", w) for w in (1, 2)]
        burn1 = parallelism()
        load1 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        print(f"- the machine now: load average (1 min) {load0:.1f} before, {load1:.1f} after; "
              f"a pure-Python loop runs {burn0:.2f}x / {burn1:.2f}x faster on 2 processes "
              "than on 1 (2.00 on two idle cores)\n")
        print("## Scaling\n")
        print("| workers | cluster start (s) | warm-up (s) | tasks | solve wall (s) | "
              "frames/s | mean task (s) | engine idle per task (ms) | idle / task |")
        print("|---|---|---|---|---|---|---|---|---|")
        for r in res:
            print(f"| {r['workers']} | {r['start_s']:.1f} | {r['warm_s']:.1f} | {r['tasks']} | "
                  f"{r['wall_s']:.2f} | {r['fps']:.2f} | {r['task_s']:.3f} | "
                  f"{r['idle_s'] * 1e3:.0f} | {r['idle_s'] / r['task_s']:.1%} |")
        ratio = res[1]["fps"] / res[0]["fps"]
        c_ratio = control[1] / control[0]
        print(f"\n2 workers / 1 worker: **{ratio:.2f}x** (target >= {TARGET_RATIO}x: "
              f"{'met' if ratio >= TARGET_RATIO else 'NOT met'}); per frame "
              f"{1e3 / res[0]['fps']:.0f} ms on one worker.\n")
        print(f"Control without Dask (the same tasks on plain processes): {control[0]:.2f} "
              f"frames/s with 1, {control[1]:.2f} with 2: **{c_ratio:.2f}x**, so the engine "
              f"keeps {ratio / c_ratio:.0%} of what this machine's second core gives.\n")
        print("## Engine overhead\n")
        print("| workers | no-op round trip, one at a time (ms) | no-op, 200 at once (ms per "
              "task) |")
        print("|---|---|---|")
        for r in res:
            print(f"| {r['workers']} | {r['trip_ms']:.1f} | {r['burst_ms']:.2f} |")
        print("\n'engine idle per task' above is what a worker spent outside tasks per task "
              "(scheduling, transfer, the client's Parquet writes, the last tasks' tail).\n")
        if args.chunk_frames:
            rows = chunking(tmp / "long", tmp, args.chunk_frames, [8, 16, 32])
            print(f"## Chunked recording ({args.chunk_frames} frames, window 8, chunks of "
                  f"{args.chunk_frames // 4})\n")
            print("| context | tasks | wall (s) | worker busy (s) | frames differing | "
                  "force count differs | track ids differ | max rel. diff s, magnitude |")
            print("|---|---|---|---|---|---|---|---|")
            for r in rows:
                print(f"| {r['context']} | {r['tasks']} | {r['wall_s']:.1f} | "
                      f"{r['busy_s']:.1f} | {r['differing']} | {r['count']} | {r['tracks']} | "
                      f"{r['rel']:.1e} |")
            print("\nChunks here are short (a quarter of the recording) so that the context "
                  "is a large share of the work; with the default 2000-frame chunks a context "
                  "of 32 adds under 2 %. A chunk whose context reaches back to frame 0 is exact; "
                  "one that starts later can differ through the warm start of its first "
                  "frames (docs/reanalyze.md).\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
