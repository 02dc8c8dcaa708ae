"""Memory of one live stream on the real service: the rise in the server's peak RSS.

Starts ``rodforce serve`` (as ``benchmarks/latency.py`` does) and opens one ``/v1/stream``
(WebSocket), then sends simulated frames (``rodforce.solver.evaluation.sequences``: two
held contacts, 532 points, 0.1 mm white noise per coordinate, fresh each frame), one at a
time, each reply awaited. Three runs:

- **largest, 2D / 3D**: the largest window (64 frames) on the finest grid the service
  takes at that window with three pooled forces (the window-state cap,
  ``sequence_runner.MAX_WINDOW_STATE_BYTES``), ``max_forces: 3``, ``time_limit_ms`` 1000
  (frames that reach it are answered by the fallback, as the service would);
  ``--largest-frames`` frames (default 80: the window fills, then slides);
- **long, 2D**: the default tracking (window 8, 1 mm grid, up to two forces) over
  ``--long-frames`` frames (default 10 000): RSS sampled every 500 frames.

Reports the server's RSS before the stream (after warm-up), its peak (``VmHWM``) during
each run and the rise; for the long run the RSS at each sample and its spread after the
first sample. Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/stream_memory.py [--quick]

``--quick``: 70 frames per largest run, 1500 long frames.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from latency import HOST, Server, rss_kb  # noqa: E402

from rodforce.solver.evaluation.sequences import make_sequences  # noqa: E402
from rodforce.solver.methods.sequence import MAX_WINDOW_FRAMES  # noqa: E402
from rodforce.solver.methods.sequence_frames import frame_state_bytes  # noqa: E402
from rodforce.solver.methods.sequence_runner import MAX_WINDOW_STATE_BYTES  # noqa: E402

RANGE_MM = (0.0, 140.0)


def finest_grid_mm(dim: int, window: int, three_forces: bool = True) -> tuple[float, int]:
    """The finest grid spacing (mm, 3 decimals) over :data:`RANGE_MM` whose window state
    fits the cap, and its candidate count."""
    span = RANGE_MM[1] - RANGE_MM[0]
    M = 2
    while window * frame_state_bytes(M + 1, dim, three_forces) <= MAX_WINDOW_STATE_BYTES:
        M += 1
    step = math.ceil(span / (M - 1) * 1000) / 1000
    return step, int(math.floor(span / step)) + 1


def _settings(body: dict, tracking: dict, contacts: dict | None = None,
              time_limit_ms: float | None = None) -> dict:
    settings = {k: v for k, v in body.items() if k != "frames"}
    settings["tracking"] = tracking
    if contacts:
        settings["contacts"] = {**settings["contacts"], **contacts}
    if time_limit_ms is not None:
        settings["time_limit_ms"] = time_limit_ms
    return settings


def run_stream(srv: Server, scenario: str, n_frames: int, tracking: dict,
               contacts: dict | None, time_limit_ms: float | None, sample_every: int = 0,
               seed: int = 5) -> dict:
    """Stream ``n_frames`` frames of one simulated sequence (cycled, fresh noise)."""
    from websockets.sync.client import connect

    seq = make_sequences(seed, 1, scenario, n_frames=12)[0]
    rng = np.random.default_rng(seed)
    body = seq.to_request(seq.noisy_frames(rng), max_forces=3)
    settings = _settings(body, tracking, contacts, time_limit_ms)
    before = rss_kb(srv.pid)
    samples, fallbacks, errors, ms = [], 0, 0, []
    with connect(f"ws://{HOST}:{srv.port}/v1/stream", max_size=2**24,
                 open_timeout=30) as ws:
        ws.send(json.dumps({"settings": settings}))
        ready = json.loads(ws.recv(timeout=60))
        if ready.get("type") != "ready":
            raise RuntimeError(f"stream refused: {ready}")
        for i in range(n_frames):
            k = i % len(seq.frames)
            pts = seq.frames[k].noisy_points(0.1, rng)
            frame = {"id": f"f{i}", "t_s": i / 15.0,
                     "centerline": {"points": np.round(pts, 4).tolist()}}
            t0 = time.perf_counter()
            ws.send(json.dumps(frame))
            reply = json.loads(ws.recv(timeout=600))
            ms.append((time.perf_counter() - t0) * 1e3)
            if "error" in reply:
                errors += 1
            elif (reply.get("solver") or {}).get("fallback"):
                fallbacks += 1
            if sample_every and (i + 1) % sample_every == 0:
                samples.append(rss_kb(srv.pid)["VmRSS"])
        ws.send(json.dumps({"type": "end"}))
        ws.recv(timeout=60)
    after = rss_kb(srv.pid)
    return {"rss_before_MiB": before["VmRSS"] / 1024,
            "peak_before_MiB": before["VmHWM"] / 1024, "peak_MiB": after["VmHWM"] / 1024,
            "rise_MiB": (after["VmHWM"] - before["VmRSS"]) / 1024,
            "rss_after_MiB": after["VmRSS"] / 1024, "samples_MiB": [s / 1024 for s in samples],
            "frames": n_frames, "errors": errors, "fallbacks": fallbacks,
            "ms_p50": float(np.median(ms))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--largest-frames", type=int, default=80)
    ap.add_argument("--long-frames", type=int, default=10_000)
    ap.add_argument("--runs", default="largest,long", help="which runs (largest, long)")
    args = ap.parse_args(argv)
    runs = set(args.runs.split(","))
    n_large = 70 if args.quick else args.largest_frames
    n_long = 1500 if args.quick else args.long_frames
    W = MAX_WINDOW_FRAMES
    print(f"# one /v1/stream on rodforce serve; window-state cap "
          f"{MAX_WINDOW_STATE_BYTES / 2**20:.0f} MiB; 0.1 mm white noise, 532 points")
    print("| run | window | grid | frames | RSS before MiB | peak MiB | rise MiB | "
          "fallbacks | errors | p50 ms/frame |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for dim, scenario in ((2, "held_pushed"), (3, "3d")) if "largest" in runs else ():
        step, M = finest_grid_mm(dim, W)
        # a fresh server per run: its peak (VmHWM) is this stream's
        with Server() as srv:
            r = run_stream(srv, scenario, n_large, {"window_frames": W, "causal": True},
                           {"grid_spacing_mm": step, "search_range_mm": list(RANGE_MM),
                            "max_forces": 3}, 1000.0)
        print(f"| largest {dim}D, 3 forces | {W} | {step} mm ({M}) | {r['frames']} | "
              f"{r['rss_before_MiB']:.0f} | {r['peak_MiB']:.0f} | {r['rise_MiB']:.0f} | "
              f"{r['fallbacks']} | {r['errors']} | {r['ms_p50']:.0f} |", flush=True)
    if "long" not in runs:
        return 0
    with Server() as srv:
        r = run_stream(srv, "held_pushed", n_long, {"window_frames": 8, "causal": True},
                       None, None, sample_every=500)
    s = np.array(r["samples_MiB"])
    spread = (s.max() - s.min()) / s[0] * 100 if len(s) else float("nan")
    print(f"| long 2D, defaults | 8 | 1.0 mm (141) | {r['frames']} | "
          f"{r['rss_before_MiB']:.0f} | {r['peak_MiB']:.0f} | {r['rise_MiB']:.0f} | "
          f"{r['fallbacks']} | {r['errors']} | {r['ms_p50']:.0f} |")
    print(f"\nlong run RSS every 500 frames (MiB): {', '.join(f'{v:.0f}' for v in s)}; "
          f"max - min = {spread:.1f} % of the first sample")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
