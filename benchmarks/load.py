"""Load test of the real service on loopback.

Starts ``rodforce serve`` on 127.0.0.1 (see ``benchmarks/latency.py``) and lets many
more clients than solver workers send frames as fast as they can, each on its own
kept-alive connection: a mix of ``known`` (70 %), ``global`` (15 %) and ``convex``
(15 %) frames with fresh 0.1 mm noise, and 5 % invalid frames (expected 422). A client
that gets 503 waits 50 ms (shorter than ``Retry-After``, to keep the pressure on) and
sends the next frame. Meanwhile a monitor polls ``/healthz`` every 100 ms.

Passes (exit 0) when: no reply other than 200, 422 (for the invalid frames only) and
503; no connection error; every ``/healthz`` answered 200; the server's resident
memory (VmRSS, /proc/PID/status) after the run is within 10 % (or 20 MB) of its value
after the first tenth of the frames. Bounded: ``--frames`` answered frames, and the
run is stopped after ``--timeout`` seconds.

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/load.py [--quick] [--frames 2000]
        [--clients 16] [--workers W] [--timeout 600]

``--quick``: 300 frames from 12 clients (about 15 s).
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import http.client  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from latency import Server, frame_bodies, percentiles, request, rss_kb  # noqa: E402

MIX = (("known", 0.70), ("global", 0.15), ("convex", 0.15))
INVALID_SHARE = 0.05
VARIANTS = 64  # distinct bodies per method (fresh noise), cycled
BACKOFF_S = 0.05
RSS_TOLERANCE = (0.10, 20 * 1024)  # relative, and absolute in kB


def build_bodies(n_cases: int) -> dict[str, list[bytes]]:
    """Encoded bodies per kind (methods, and "invalid")."""
    frames = frame_bodies(n_cases)
    rng = np.random.default_rng(77)
    out: dict[str, list[bytes]] = {}
    for m, _ in MIX:
        bodies = []
        for i in range(VARIANTS):
            b = json.loads(json.dumps(frames[m][i % n_cases]))
            pts = np.asarray(b["centerline"]["points"])
            b["centerline"]["points"] = np.round(pts + rng.normal(0, 0.02, pts.shape),
                                                 4).tolist()
            bodies.append(json.dumps(b).encode())
        out[m] = bodies
    bad = []
    for i in range(VARIANTS):  # a NaN, too few points, an unknown method, zero stiffness
        b = json.loads(json.dumps(frames["known"][i % n_cases]))
        kind = i % 4
        if kind == 0:
            text = json.dumps(b).replace(str(b["centerline"]["points"][3][1]), "NaN", 1)
            bad.append(text.encode())
            continue
        if kind == 1:
            b["centerline"]["points"] = b["centerline"]["points"][:5]
        elif kind == 2:
            b["method"] = "magic"
        else:
            b["instrument"] = {"bending_stiffness_Nmm2": 0}
        bad.append(json.dumps(b).encode())
    out["invalid"] = bad
    return out


class Load:
    """Shared state of one run (counts under a lock)."""

    def __init__(self, target: int, deadline: float):
        self.lock = threading.Lock()
        self.target, self.deadline = target, deadline
        self.answered = 0  # 200 and 422 replies
        self.statuses: dict[tuple[str, int], int] = {}
        self.latency: dict[int, list[float]] = {200: [], 422: [], 503: []}
        self.errors: list[str] = []
        self.health: list[tuple[int, float]] = []
        self.rss: list[tuple[int, dict]] = []
        self.done = threading.Event()

    def record(self, kind: str, status: int, ms: float) -> bool:
        """Count one reply; False once the run is over."""
        with self.lock:
            self.statuses[(kind, status)] = self.statuses.get((kind, status), 0) + 1
            self.latency.setdefault(status, []).append(ms)
            if status in (200, 422):
                self.answered += 1
            over = self.answered >= self.target or time.monotonic() > self.deadline
            if over:
                self.done.set()
            return not over


def client(srv: Server, bodies: dict[str, list[bytes]], load: Load, seed: int) -> None:
    rng = np.random.default_rng(seed)
    kinds = [m for m, _ in MIX] + ["invalid"]
    weights = np.array([w * (1 - INVALID_SHARE) for _, w in MIX] + [INVALID_SHARE])
    conn = srv.connect()
    while not load.done.is_set():
        kind = kinds[rng.choice(len(kinds), p=weights / weights.sum())]
        body = bodies[kind][int(rng.integers(len(bodies[kind])))]
        t0 = time.perf_counter()
        try:
            status, _ = request(conn, "POST", "/v1/estimate", body)
        except (OSError, http.client.HTTPException) as exc:
            with load.lock:
                load.errors.append(f"{kind}: {type(exc).__name__}: {exc}")
            conn.close()
            conn = srv.connect()
            continue
        if not load.record(kind, status, (time.perf_counter() - t0) * 1e3):
            break
        if status == 503:
            time.sleep(BACKOFF_S)
    conn.close()


def monitor(srv: Server, load: Load) -> None:
    """/healthz every 100 ms, and the server's RSS at each tenth of the target."""
    conn = srv.connect(timeout=10)
    next_tenth = 1
    while not load.done.is_set():
        t0 = time.perf_counter()
        try:
            status, _ = request(conn, "GET", "/healthz")
        except (OSError, http.client.HTTPException):
            status = -1
            conn.close()
            conn = srv.connect(timeout=10)
        load.health.append((status, (time.perf_counter() - t0) * 1e3))
        if load.answered >= next_tenth * load.target / 10:
            load.rss.append((load.answered, rss_kb(srv.pid)))
            next_tenth += 1
        time.sleep(0.1)
    conn.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="300 frames, 12 clients")
    ap.add_argument("--frames", type=int, default=None, help="answered frames (2000)")
    ap.add_argument("--clients", type=int, default=None, help="concurrent clients (16)")
    ap.add_argument("--workers", type=int, default=None, help="server worker threads")
    ap.add_argument("--timeout", type=float, default=600.0, help="stop the run after (s)")
    args = ap.parse_args(argv)
    frames = args.frames or (300 if args.quick else 2000)
    clients = args.clients or (12 if args.quick else 16)
    bodies = build_bodies(8 if args.quick else 16)
    with Server(workers=args.workers) as srv:
        ready = json.loads(request(srv.connect(), "GET", "/readyz")[1])
        conn = srv.connect()
        for m, _ in MIX:  # warm: one of each, not counted
            request(conn, "POST", "/v1/estimate", bodies[m][0])
        conn.close()
        rss_ready = rss_kb(srv.pid)
        load = Load(frames, time.monotonic() + args.timeout)
        threads = [threading.Thread(target=client, args=(srv, bodies, load, i))
                   for i in range(clients)]
        watcher = threading.Thread(target=monitor, args=(srv, load))
        t0 = time.perf_counter()
        watcher.start()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall = time.perf_counter() - t0
        load.done.set()
        watcher.join()
        rss_end = rss_kb(srv.pid)
        status, metrics = request(srv.connect(), "GET", "/metrics")
        alive = srv.proc.poll() is None
    return report(load, ready, clients, frames, wall, rss_ready, rss_end, metrics, alive,
                  args)


def report(load, ready, clients, frames, wall, rss_ready, rss_end, metrics, alive, args) -> int:
    bad_status = {k: v for k, v in load.statuses.items()
                  if not (k[1] in (200, 503) and k[0] != "invalid"
                          or k == ("invalid", 422) or k == ("invalid", 503))}
    health_bad = [s for s, _ in load.health if s != 200]
    rss_first = load.rss[0][1]["VmRSS"] if load.rss else rss_ready["VmRSS"]
    growth = rss_end["VmRSS"] - rss_first
    flat = growth <= max(RSS_TOLERANCE[0] * rss_first, RSS_TOLERANCE[1])
    queue_full = next((ln.split()[-1] for ln in metrics.decode().splitlines()
                       if ln.startswith('rodforce_rejections_total{reason="queue_full"}')), "0")
    ok = not bad_status and not load.errors and not health_bad and flat and alive
    n503 = sum(v for k, v in load.statuses.items() if k[1] == 503)
    print("# Load on loopback (benchmarks/load.py)")
    print()
    print(f"{clients} clients against {ready['workers']} solver workers (queue "
          f"{ready['queue_size']}) on 127.0.0.1, until {frames} frames were answered; mix "
          + ", ".join(f"{m} {w:.0%}" for m, w in MIX)
          + f" of valid frames, {INVALID_SHARE:.0%} invalid ones; 503 -> retry after "
            f"{BACKOFF_S * 1e3:.0f} ms.")
    print()
    print("| replies | count | p50 ms | p95 ms | p99 ms | max ms |")
    print("|---|---|---|---|---|---|")
    for status in (200, 422, 503):
        ms = load.latency.get(status, [])
        p = percentiles(ms)
        mx = max(ms) if ms else float("nan")
        print(f"| {status} | {len(ms)} | {p[0]:.1f} | {p[1]:.1f} | {p[2]:.1f} | {mx:.1f} |")
    print()
    by_kind = ", ".join(f"{k[0]} {k[1]}: {v}" for k, v in sorted(load.statuses.items()))
    hl = [ms for _, ms in load.health]
    print(f"- wall time {wall:.1f} s; {load.answered / wall:.1f} answered frames/s; "
          f"503 share {n503 / max(sum(load.statuses.values()), 1):.1%} "
          f"(server counted {queue_full} queue_full rejections)")
    print(f"- replies by kind: {by_kind}")
    print(f"- unexpected replies: {bad_status or 'none'}; connection errors: "
          f"{len(load.errors)}{' ' + load.errors[0] if load.errors else ''}")
    print(f"- /healthz: {len(hl)} polls, {len(health_bad)} not 200, p50 "
          f"{percentiles(hl)[0]:.1f} ms, max {max(hl) if hl else float('nan'):.1f} ms")
    print(f"- server RSS (VmRSS): {rss_ready['VmRSS'] / 1024:.1f} MB when ready, "
          f"{rss_first / 1024:.1f} MB after the first tenth, {rss_end['VmRSS'] / 1024:.1f} MB "
          f"at the end (growth {growth / 1024:+.1f} MB: {'flat' if flat else 'GROWING'}); "
          f"peak (VmHWM) {rss_end['VmHWM'] / 1024:.1f} MB")
    print("- RSS by answered frames: " + ", ".join(
        f"{n}: {r['VmRSS'] / 1024:.1f} MB" for n, r in load.rss))
    print(f"- server alive at the end: {alive}")
    print(f"- result: {'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
