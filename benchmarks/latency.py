"""Latency of the real HTTP service, and what HTTP adds to the solve.

Starts ``rodforce serve`` (uvicorn) as a subprocess on 127.0.0.1 with single-threaded
BLAS, and sends simulated frames (``rodforce.solver.evaluation.synthetic``, planar, two contacts,
0.1 mm
noise per coordinate, 532 nodes) for the methods ``known`` (true positions given),
``convex`` and ``global`` (positions searched over 0-140 mm, 1 mm grid, up to 2
forces), one after another (concurrency 1) and from 4 clients at once. Each client
keeps one HTTP/1.1 connection, as a workstation would. Reports p50/p95/p99 of the
client-side latency and frames per second, and the in-process time of
``rodforce.solver.methods.estimate.estimate`` on the same frames (each right after its
request at concurrency 1, so both see the same load), so the HTTP overhead shows: for
``known`` it is printed on its own line (HTTP p50 at concurrency 1 minus in-process p50,
both of this run; issue 23 asks for at most 1.5 ms).

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/latency.py [--quick] [--frames N]
        [--workers W] [--methods known,convex,global] [--concurrency 1,4]

``--quick`` (40 frames per setting) finishes in about a minute; the default is 200.
``--quick --methods known --concurrency 1`` measures the HTTP overhead alone (seconds).

``--baseline REV`` measures only the HTTP overhead of ``known`` (concurrency 1), on a
server running git revision REV's code (a temporary worktree,
:mod:`benchmarks.baseline`), then on this code, then on REV's again, on the same frames,
and prints the three with this code's overhead ÷ the mean of the baseline's two.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import http.client  # noqa: E402
import json  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

HOST = "127.0.0.1"  # loopback only: these scripts never listen on another interface
SEED, NOISE_SEED, NOISE_MM = 4242, 4243, 0.1
METHODS = ("known", "convex", "global")
OVERHEAD_TARGET_MS = 1.5  # issue 23: HTTP p50 minus in-process p50 for known


# -- the server ---------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


class Server:
    """``rodforce serve`` in a subprocess on 127.0.0.1; ``with Server(...) as srv``.

    ``srv.pid`` is the server process (uvicorn runs in it), ``srv.port`` its port, and
    ``srv.log`` the file with its stderr (JSON log lines).
    """

    def __init__(self, workers: int | None = None, env: dict[str, str] | None = None,
                 ready_timeout_s: float = 120.0, code: Path | None = None):
        self.workers = workers
        self.extra_env = env or {}
        self.ready_timeout_s = ready_timeout_s
        # Where the server's rodforce comes from (its PYTHONPATH and working directory):
        # this checkout, or another revision's package (benchmarks.baseline.checkout).
        self.code = code or ROOT

    def __enter__(self) -> Server:
        self._logdir = tempfile.TemporaryDirectory(prefix="rodforce-bench-")
        self.log = Path(self._logdir.name) / "server.log"
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
               "OMP_NUM_THREADS": "1", "PYTHONPATH": str(self.code), **self.extra_env}
        for _attempt in range(3):  # another process may take the free port first
            self.port = free_port()
            argv = [sys.executable, "-m", "rodforce.app.cli", "serve", "--host", HOST,
                    "--port", str(self.port)]
            if self.workers:
                argv += ["--workers", str(self.workers)]
            self._err = open(self.log, "wb")  # noqa: SIM115
            self.proc = subprocess.Popen(argv, cwd=self.code, env=env, stdout=subprocess.DEVNULL,
                                         stderr=self._err)
            if self._wait_ready():
                self.pid = self.proc.pid
                return self
            self._stop()
        raise RuntimeError(f"the server did not become ready; log:\n{self.log.read_text()[-2000:]}")

    def _wait_ready(self) -> bool:
        t0 = time.monotonic()
        while time.monotonic() - t0 < self.ready_timeout_s:
            if self.proc.poll() is not None:
                return False
            try:
                status, _ = request(self.connect(timeout=2), "GET", "/readyz")
                if status == 200:
                    return True
            except OSError:
                pass
            time.sleep(0.1)
        return False

    def connect(self, timeout: float = 60.0) -> http.client.HTTPConnection:
        return http.client.HTTPConnection(HOST, self.port, timeout=timeout)

    def _stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._err.close()

    def __exit__(self, *exc) -> None:
        self._stop()
        self._logdir.cleanup()


def _response(conn: http.client.HTTPConnection, method: str, path: str,
              body: bytes | None) -> tuple[http.client.HTTPResponse, bytes]:
    """One request on a kept-alive connection: the response, and its body read."""
    headers = {"Content-Type": "application/json"} if body is not None else {}
    conn.request(method, path, body=body, headers=headers)
    r = conn.getresponse()
    return r, r.read()


def request(conn: http.client.HTTPConnection, method: str, path: str,
            body: bytes | None = None) -> tuple[int, bytes]:
    """One request on a kept-alive connection: (status, body)."""
    r, content = _response(conn, method, path, body)
    return r.status, content


def request_id(conn: http.client.HTTPConnection, path: str, body: bytes
               ) -> tuple[int, str | None]:
    """One POST on a kept-alive connection: (status, the reply's ``X-Request-ID``), which
    names the request's line in the server's log."""
    r, _ = _response(conn, "POST", path, body)
    return r.status, r.getheader("x-request-id")


def logged_requests(log: Path) -> dict[str, dict]:
    """The server's request log lines by request id (``duration_ms``, ``queue_ms``,
    ``solve_ms`` as the middleware logs them)."""
    out = {}
    for line in log.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if rec.get("msg") == "request" and "request_id" in rec:
            out[rec["request_id"]] = rec
    return out


def overhead_split(res: dict, inproc: list[float], log: Path) -> dict[str, float] | None:
    """Medians over the paired frames of where the HTTP overhead goes (ms): outside the
    server process's app (client, network, uvicorn: client time minus the logged
    duration), the app outside the solve (the logged duration minus queue and solve:
    routing and reading the JSON in the main process, the hand-over to the worker and
    back, validating the body and writing the reply's JSON in the worker) and the worker
    around the solve (its logged solve time minus the in-process one: the reply's
    rendering, and any difference of the process itself)."""
    logged = logged_requests(log)
    rows = []
    for rid, client_ms, own_ms in zip(res["ids"], res["latency_ms"], inproc, strict=True):
        rec = logged.get(rid or "")
        if rec is None or "solve_ms" not in rec:
            continue
        dur, queue, solve = rec["duration_ms"], rec.get("queue_ms", 0.0), rec["solve_ms"]
        rows.append((client_ms - dur, dur - queue - solve, solve - own_ms))
    if not rows:
        return None
    a = np.array(rows)
    return {"outside": float(np.median(a[:, 0])), "main": float(np.median(a[:, 1])),
            "worker": float(np.median(a[:, 2])), "frames": len(rows)}


def rss_kb(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM (peak) of a process in kB, from /proc/PID/status."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(value.split()[0])
    return out


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far, from /proc/PID/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# -- frames -------------------------------------------------------------------------------
def frame_bodies(count: int, seed: int = SEED) -> dict[str, list[dict]]:
    """Request bodies per method for ``count`` simulated planar frames (0.1 mm noise)."""
    from rodforce.solver.evaluation.synthetic import make_cases

    cases = make_cases(seed, count, family="planar", n_forces=2)
    rng = np.random.default_rng(NOISE_SEED)
    out: dict[str, list[dict]] = {m: [] for m in METHODS}
    for case in cases:
        common = {
            "centerline": {"points": np.round(case.noisy_points(NOISE_MM, rng), 4).tolist()},
            "instrument": {"bending_stiffness_Nmm2": [list(r) for r in case.ei_table]},
            "friction": {"coefficient": 0.3, "sliding": "unknown"},
        }
        out["known"].append({**common, "method": "known", "contacts": {
            "known_positions_mm": [round(float(s), 2) for s in case.true_s_mm]}})
        search = {"max_forces": 2, "min_forces": 1, "search_range_mm": [0.0, 140.0],
                  "grid_spacing_mm": 1.0}
        for m in ("convex", "global"):
            out[m].append({**common, "method": m, "contacts": search})
    return out


def percentiles(ms: list[float]) -> tuple[float, float, float]:
    if not ms:
        return (float("nan"),) * 3
    p = np.percentile(np.asarray(ms), [50, 95, 99])
    return float(p[0]), float(p[1]), float(p[2])


# -- measuring ----------------------------------------------------------------------------
def run_clients(server: Server, bodies: list[bytes], clients: int) -> dict:
    """Send every body once, from ``clients`` threads (one connection each)."""
    lock = threading.Lock()
    todo = list(range(len(bodies)))
    lat: list[float] = []
    statuses: dict[int, int] = {}

    def client() -> None:
        conn = server.connect()
        while True:
            with lock:
                if not todo:
                    break
                i = todo.pop(0)
            t0 = time.perf_counter()
            status, _ = request(conn, "POST", "/v1/estimate", bodies[i])
            dt = (time.perf_counter() - t0) * 1e3
            with lock:
                statuses[status] = statuses.get(status, 0) + 1
                if status == 200:
                    lat.append(dt)
        conn.close()

    threads = [threading.Thread(target=client) for _ in range(clients)]
    t0, c0 = time.perf_counter(), cpu_s(server.pid)
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    return {"latency_ms": lat, "statuses": statuses, "wall_s": wall,
            "fps": statuses.get(200, 0) / wall, "cpu": (cpu_s(server.pid) - c0) / wall}


def solver_problems(bodies: list[dict], time_limit_ms: float = 5000.0) -> list:
    """The frames as the solver sees them (validated, problems built), solvers warmed."""
    import dataclasses

    from rodforce.app.schemas import EstimateRequest
    from rodforce.solver.methods.estimate import estimate, load_methods

    load_methods()
    problems = [dataclasses.replace(EstimateRequest.model_validate(b).to_problem(),
                                    time_limit_ms=time_limit_ms) for b in bodies]
    estimate(problems[0])  # warm caches
    return problems


def estimate_ms(problem) -> float:
    """``rodforce.solver.methods.estimate.estimate`` on one problem, in this process (one
    thread): validation and problem building excluded, as the solver sees them."""
    from rodforce.solver.methods.estimate import estimate

    t0 = time.perf_counter()
    estimate(problem)
    return (time.perf_counter() - t0) * 1e3


def in_process_ms(bodies: list[dict], time_limit_ms: float = 5000.0) -> list[float]:
    """:func:`estimate_ms` of every frame, one after another."""
    return [estimate_ms(p) for p in solver_problems(bodies, time_limit_ms)]


def run_paired(server: Server, bodies: list[bytes], problems: list) -> tuple[dict, list[float]]:
    """Concurrency 1 with the in-process time taken in between: frame i over HTTP, then
    frame i in this process, so that both see the same load on the machine (other jobs
    come and go; measured one after the other, the difference of two p50s drifts by
    milliseconds). Frames per second and server CPU count the HTTP requests' time only.

    Returns the :func:`run_clients` dict (with ``paired_ms``, each frame's HTTP time
    minus its in-process time) and the in-process times (ms)."""
    conn = server.connect()
    lat: list[float] = []
    inproc: list[float] = []
    paired: list[float] = []  # HTTP minus in-process, frame by frame
    ids: list[str | None] = []  # the 200s' request ids, for the split
    statuses: dict[int, int] = {}
    busy, c0 = 0.0, cpu_s(server.pid)
    for body, problem in zip(bodies, problems, strict=True):
        t0 = time.perf_counter()
        status, rid = request_id(conn, "/v1/estimate", body)
        dt = time.perf_counter() - t0
        busy += dt
        statuses[status] = statuses.get(status, 0) + 1
        own = estimate_ms(problem)
        if status == 200:
            inproc.append(own)
            lat.append(dt * 1e3)
            paired.append(dt * 1e3 - own)
            ids.append(rid)
    conn.close()
    cpu = cpu_s(server.pid) - c0
    res = {"latency_ms": lat, "statuses": statuses, "wall_s": busy, "paired_ms": paired,
           "fps": statuses.get(200, 0) / busy, "cpu": cpu / busy, "ids": ids,
           "cpu_ms_per_frame": cpu * 1e3 / max(len(lat), 1)}
    return res, inproc


def overhead_against(rev: str, bodies: list[bytes], problems: list,
                     workers: int | None) -> int:
    """``--baseline``: the HTTP overhead of ``known`` on REV's server, this code's, and
    REV's again (the machine's speed drifts: the two baseline runs show by how much)."""
    from benchmarks.baseline import checkout, revision

    runs = []
    with checkout(rev) as pkg:
        for label, code in ((revision(rev), pkg), ("this code", None), (revision(rev), pkg)):
            with Server(workers=workers, code=code) as srv:
                request(srv.connect(), "POST", "/v1/estimate", bodies[0])
                res, inproc = run_paired(srv, bodies, problems)
            p50, i50 = percentiles(res["latency_ms"])[0], percentiles(inproc)[0]
            runs.append((label, p50, i50, percentiles(res["paired_ms"])[0],
                         res["cpu_ms_per_frame"], res["statuses"]))
    print("# HTTP overhead of `known` against a baseline (benchmarks/latency.py --baseline)")
    print()
    print(f"{len(bodies)} simulated planar frames (two contacts, {NOISE_MM} mm noise, 532 "
          "nodes), concurrency 1, each frame's in-process solve timed right after its "
          "request; overhead = HTTP p50 minus in-process p50. Baseline, this code, "
          "baseline again, one after another.")
    print()
    print("| server | HTTP p50 ms | in-process p50 ms | overhead p50 ms | median of the "
          "frames' differences ms | main-process CPU ms a request | non-200 |")
    print("|---|---|---|---|---|---|---|")
    for label, p50, i50, paired, cpu, statuses in runs:
        other = {k: v for k, v in statuses.items() if k != 200}
        print(f"| {label} | {p50:.2f} | {i50:.2f} | {p50 - i50:.2f} | {paired:.2f} | "
              f"{cpu:.2f} | {other or 0} |")
    base = (runs[0][1] - runs[0][2] + runs[2][1] - runs[2][2]) / 2
    now = runs[1][1] - runs[1][2]
    verdict = "met" if now <= OVERHEAD_TARGET_MS else "not met"
    print()
    print(f"Overhead now {now:.2f} ms, baseline mean {base:.2f} ms: {now / base:.2f}× "
          f"(target <= {OVERHEAD_TARGET_MS} ms: {verdict}).")
    return 1 if any(set(r[5]) - {200} for r in runs) else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="40 frames per setting")
    ap.add_argument("--frames", type=int, default=None, help="frames per setting (200)")
    ap.add_argument("--workers", type=int, default=None, help="server worker threads")
    ap.add_argument("--concurrency", default="1,4")
    ap.add_argument("--methods", default=",".join(METHODS),
                    help="comma-separated, of " + ", ".join(METHODS))
    ap.add_argument("--baseline", default=None, metavar="REV",
                    help="only the HTTP overhead of known, against git revision REV's "
                         "server in the same run")
    args = ap.parse_args(argv)
    n = args.frames or (40 if args.quick else 200)
    levels = [int(c) for c in args.concurrency.split(",")]
    methods = [m for m in args.methods.split(",") if m]
    if not methods or set(methods) - set(METHODS):
        ap.error(f"--methods: choose from {', '.join(METHODS)}")
    t_start = time.perf_counter()
    if args.baseline:
        known = frame_bodies(n)["known"]
        return overhead_against(args.baseline, [json.dumps(b).encode() for b in known],
                                solver_problems(known), args.workers)
    frames = frame_bodies(n)
    encoded = {m: [json.dumps(b).encode() for b in frames[m]] for m in methods}
    rows = []
    with Server(workers=args.workers) as srv:
        ready = json.loads(request(srv.connect(), "GET", "/readyz")[1])
        conn = srv.connect()
        for m in methods:  # one unmeasured request per method: connection and caches
            request(conn, "POST", "/v1/estimate", encoded[m][0])
        conn.close()
        inproc: dict[str, list[float]] = {}
        for m in methods:
            for c in levels:
                if c == 1:  # in-process times interleaved with these requests
                    res, inproc[m] = run_paired(srv, encoded[m], solver_problems(frames[m]))
                    time.sleep(0.2)  # the last request's log line
                    res["split"] = overhead_split(res, inproc[m], srv.log)
                else:
                    res = run_clients(srv, encoded[m], c)
                rows.append((m, c, res))
    for m in methods:
        if m not in inproc:  # no concurrency-1 row
            inproc[m] = in_process_ms(frames[m])

    print("# Latency over HTTP (benchmarks/latency.py)")
    print()
    print(f"Real server (`rodforce serve`, uvicorn) on 127.0.0.1, {ready['workers']} solver "
          f"workers, queue {ready['queue_size']}; {n} simulated planar frames per row (two "
          f"contacts, {NOISE_MM} mm noise, 532 nodes); `known` with the true positions, "
          "`convex` and `global` searching 0-140 mm on a 1 mm grid for up to 2 forces. "
          "Latency is client-side wall time per request on a kept-alive connection; "
          "in-process is `rodforce.solver.methods.estimate.estimate` on the same frames in "
          "one thread "
          "(no HTTP, no validation), each frame right after its request at concurrency 1. "
          "HTTP overhead = HTTP p50 at concurrency 1 minus "
          "in-process p50. Server CPU = the server process's CPU time over the wall time "
          "(1.0 = one core busy). Single-threaded BLAS.")
    print()
    print("| method | clients | frames | p50 ms | p95 ms | p99 ms | frames/s | in-process p50 ms "
          "| in-process p95 ms | in-process p99 ms | HTTP overhead p50 ms | server CPU "
          "| non-200 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for m, c, res in rows:
        p50, p95, p99 = percentiles(res["latency_ms"])
        i50, i95, i99 = percentiles(inproc[m])
        other = {k: v for k, v in res["statuses"].items() if k != 200}
        overhead = f"{p50 - i50:.1f}" if c == 1 else ""
        print(f"| {m} | {c} | {res['statuses'].get(200, 0)} | {p50:.1f} | {p95:.1f} | "
              f"{p99:.1f} | {res['fps']:.1f} | {i50:.1f} | {i95:.1f} | {i99:.1f} | "
              f"{overhead} | {res['cpu']:.2f} | {other or 0} |")
    for m, c, res in rows:
        if m == "known" and c == 1:
            p50, i50 = percentiles(res["latency_ms"])[0], percentiles(inproc[m])[0]
            verdict = "met" if p50 - i50 <= OVERHEAD_TARGET_MS else "not met"
            print()
            print(f"HTTP overhead, known: HTTP p50 {p50:.2f} ms - in-process p50 {i50:.2f} ms "
                  f"= {p50 - i50:.2f} ms (target <= {OVERHEAD_TARGET_MS} ms: {verdict}); "
                  f"median of the frames' own differences "
                  f"{percentiles(res['paired_ms'])[0]:.2f} ms.")
            if (sp := res.get("split")) is not None:
                print(f"Where it goes (medians over {sp['frames']} frames): outside the "
                      f"server's app (client, loopback, uvicorn) {sp['outside']:.2f} ms; "
                      f"the app outside the solve (the main process: routing, reading "
                      f"the JSON, the hand-over to the worker process and back; the "
                      f"worker: validating the body, writing the reply's JSON) "
                      f"{sp['main']:.2f} ms; "
                      f"the worker around the solve (rendering the reply) "
                      f"{sp['worker']:.2f} ms. The main process's CPU: "
                      f"{res['cpu_ms_per_frame']:.2f} ms a request.")
    print()
    print(f"Total wall time {time.perf_counter() - t_start:.0f} s.")
    failed = any(set(res["statuses"]) - {200} for _, _, res in rows)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
