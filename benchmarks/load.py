"""Load test of the real service on loopback: replies, health, memory, and what worker
processes give.

Every run starts ``rodforce serve`` on 127.0.0.1 (``benchmarks/latency.py``'s ``Server``)
and lets clients, each on its own kept-alive connection, send frames (532 nodes, fresh
0.02 mm noise per body) as fast as they can. Memory is the resident set (VmRSS) of the
server and its child processes (the worker processes, multiprocessing's resource
tracker) summed, read from ``/proc``; CPU is the user + system time of the server's main
process and of its children, from ``/proc/PID/stat``.

The default (mixed) run: more clients than workers, a mix of ``known`` (70 %),
``global`` (15 %) and ``convex`` (15 %) frames and 5 % invalid frames (expected 422). A
client that gets 503 waits 50 ms (shorter than ``Retry-After``, to keep the pressure on).
A monitor polls ``/healthz`` every 100 ms. Passes when: no reply other than 200, 422 (the
invalid frames only) and 503; no connection error; every ``/healthz`` 200; the memory
after the run within 10 % (or 20 MB) of its value after the first tenth of the frames.

``--compare-workers 1,2``: frames/s side by side, for each mix of ``--mixes`` (every
frame ``known``, then every frame ``global``): the threads backend with the largest
count, and worker processes with each count, the queue as long as the clients so that
no 503 is sent. All servers run at once and take turns, in interleaved rounds, so that a
change in the (shared) machine's load over the minutes hits every setup alike; the
machine's own parallelism (2 busy processes' work relative to 1) is measured before and
after. Passes when every reply is 200, each server's memory is flat over its frames (4000
a mix: 8000), and the largest process count n gives at least ``TARGET_SPEEDUP`` x n the
frames/s of 1 process (issue 23: 2 processes >= 1.8 x 1 on 2 cores). CPU per frame in the
main process (HTTP, JSON, validation, hand-over), in the workers (the solve) and in the
clients says where the time goes.

``--retry-storm``: 16 clients that retry every 503 at once (no backoff) against the
default queue (2 x workers) and admission wait (``RODFORCE_ADMISSION_WAIT_MS``), the same
without the wait (every 503 at once), and the same clients with a queue long enough that
no 503 is sent (all three interleaved): the solvers' frames/s lost to the storm (target
at most ``STORM_LOSS``, with the defaults).

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/load.py [--quick] [--frames 2000]
        [--clients 16] [--workers W] [--worker-kind processes|threads] [--timeout 600]
        [--compare-workers 1,2] [--retry-storm] [--mixes known,global]

``--quick``: 300 frames from 12 clients (about 15 s); with ``--compare-workers`` and
``--retry-storm`` 600 and 400 frames a setup and mix instead of 4000 and 2000. Results on
a shared machine are noisy: the load average is printed before and after.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import datetime  # noqa: E402
import http.client  # noqa: E402
import json  # noqa: E402
import pickle  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from latency import (  # noqa: E402
    HOST,
    ROOT,
    Server,
    cpu_s,
    frame_bodies,
    percentiles,
    request,
    rss_kb,
)
from machine import parallelism  # noqa: E402

MIX = (("known", 0.70), ("global", 0.15), ("convex", 0.15))
INVALID_SHARE = 0.05
VARIANTS = 64  # distinct bodies per method (fresh noise), cycled
BACKOFF_S = 0.05
RSS_TOLERANCE = (0.10, 20 * 1024)  # relative, and absolute in kB
TARGET_SPEEDUP = 0.9  # x the frames/s of 1 process, per process (issue 23: 1.8 x for 2)
STORM_LOSS = 0.10
STORM_CLIENTS = 16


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


# -- the server's processes ---------------------------------------------------------------
def children(pid: int) -> list[int]:
    """The live child processes of ``pid`` (from /proc/*/stat)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue  # ended meanwhile
            if ppid == pid:
                out.append(int(d.name))
    return out


def tree_rss_kb(pid: int) -> int:
    """VmRSS of ``pid`` and its children, summed (kB)."""
    total = 0
    for p in [pid, *children(pid)]:
        try:
            total += rss_kb(p)["VmRSS"]
        except (OSError, KeyError):
            pass
    return total


def tree_cpu(pid: int) -> tuple[float, float]:
    """CPU seconds so far of ``pid`` and of its live children."""
    kids = 0.0
    for p in children(pid):
        try:
            kids += cpu_s(p)
        except OSError:
            pass
    return cpu_s(pid), kids


# -- one run ------------------------------------------------------------------------------
@dataclass
class Load:
    """Shared state of one run (counts under a lock)."""

    target: int
    deadline: float
    kinds: list[str]
    weights: np.ndarray
    backoff_s: float
    server_pid: int
    lock: threading.Lock = field(default_factory=threading.Lock)
    answered: int = 0  # 200 and 422 replies
    statuses: dict = field(default_factory=dict)
    latency: dict = field(default_factory=lambda: {200: [], 422: [], 503: []})
    errors: list = field(default_factory=list)
    health: list = field(default_factory=list)
    rss: list = field(default_factory=list)  # (answered, kB of the tree)
    done: threading.Event = field(default_factory=threading.Event)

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

    def count(self, status: int) -> int:
        return sum(v for (_, s), v in self.statuses.items() if s == status)


class RawConn:
    """A kept-alive HTTP/1.1 connection that sends prebuilt requests and reads only the
    status and the body's length: the clients share the server's cores, so they should
    cost it as little as possible (http.client costs several times more per request)."""

    def __init__(self, port: int, timeout: float = 60.0) -> None:
        self.sock = socket.create_connection((HOST, port), timeout=timeout)
        self.buf = b""

    def post(self, raw: bytes) -> int:
        self.sock.sendall(raw)
        while (end := self.buf.find(b"\r\n\r\n")) < 0:
            self._recv()
        head, self.buf = self.buf[:end].lower(), self.buf[end + 4:]
        status = int(head[9:12])
        at = head.find(b"content-length:")
        length = 0
        if at >= 0:
            eol = head.find(b"\r\n", at)
            length = int(head[at + 15:eol if eol >= 0 else None])
        while len(self.buf) < length:
            self._recv()
        self.buf = self.buf[length:]
        if b"connection: close" in head:
            raise ConnectionResetError("the server closed the connection")
        return status

    def _recv(self) -> None:
        chunk = self.sock.recv(1 << 16)
        if not chunk:
            raise ConnectionResetError("the server closed the connection")
        self.buf += chunk

    def close(self) -> None:
        self.sock.close()


def raw_request(body: bytes) -> bytes:
    return (b"POST /v1/estimate HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/"
            b"json\r\nContent-Length: " + str(len(body)).encode() + b"\r\n\r\n" + body)


def client(srv: Server, bodies: dict[str, list[bytes]], load: Load, seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = load.weights / load.weights.sum()
    raws = {k: [raw_request(b) for b in v] for k, v in bodies.items() if k in load.kinds}
    conn = RawConn(srv.port)
    while not load.done.is_set():
        kind = load.kinds[rng.choice(len(load.kinds), p=p)]
        raw = raws[kind][int(rng.integers(len(raws[kind])))]
        t0 = time.perf_counter()
        try:
            status = conn.post(raw)
        except (OSError, ValueError) as exc:
            with load.lock:
                load.errors.append(f"{kind}: {type(exc).__name__}: {exc}")
            conn.close()
            conn = RawConn(srv.port)
            continue
        if not load.record(kind, status, (time.perf_counter() - t0) * 1e3):
            break
        if status == 503 and load.backoff_s:
            time.sleep(load.backoff_s)
    conn.close()


def monitor(srv: Server, load: Load, health: bool) -> None:
    """/healthz every 100 ms (when ``health``), the memory at each tenth of the target."""
    conn = srv.connect(timeout=10)
    next_tenth = 1
    while not load.done.is_set():
        if health:
            t0 = time.perf_counter()
            try:
                status, _ = request(conn, "GET", "/healthz")
            except (OSError, http.client.HTTPException):
                status = -1
                conn.close()
                conn = srv.connect(timeout=10)
            load.health.append((status, (time.perf_counter() - t0) * 1e3))
        if load.answered >= next_tenth * load.target / 10:
            load.rss.append((load.answered, tree_rss_kb(load.server_pid)))
            next_tenth += 1
        time.sleep(0.1)
    conn.close()


@dataclass
class Run:
    load: Load
    wall: float
    rss_ready: int
    rss_end: int
    cpu_main: float
    cpu_workers: float
    cpu_here: float  # this process (the clients)
    metrics: str
    alive: bool

    @property
    def fps(self) -> float:
        return self.load.count(200) / self.wall

    @property
    def flat(self) -> tuple[bool, int, int]:
        first = self.load.rss[0][1] if self.load.rss else self.rss_ready
        growth = self.rss_end - first
        return growth <= max(RSS_TOLERANCE[0] * first, RSS_TOLERANCE[1]), first, growth


def run(srv: Server, bodies, mix, frames: int, clients: int, timeout: float,
        backoff_s: float, health: bool = False) -> Run:
    """``frames`` answered frames from ``clients`` clients on a running server."""
    conn = srv.connect()
    for m, _ in mix:  # warm: one of each, not counted
        if m != "invalid":
            request(conn, "POST", "/v1/estimate", bodies[m][0])
    conn.close()
    kinds = [m for m, _ in mix]
    load = Load(frames, time.monotonic() + timeout, kinds, np.array([w for _, w in mix]),
                backoff_s, srv.pid)
    rss_ready = tree_rss_kb(srv.pid)
    main0, kids0 = tree_cpu(srv.pid)
    here0 = sum(os.times()[:2])
    threads = [threading.Thread(target=client, args=(srv, bodies, load, i))
               for i in range(clients)]
    watcher = threading.Thread(target=monitor, args=(srv, load, health))
    t0 = time.perf_counter()
    watcher.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    load.done.set()
    watcher.join()
    main1, kids1 = tree_cpu(srv.pid)
    here1 = sum(os.times()[:2])
    rss_end = tree_rss_kb(srv.pid)
    _, metrics = request(srv.connect(), "GET", "/metrics")
    return Run(load, wall, rss_ready, rss_end, main1 - main0, kids1 - kids0, here1 - here0,
               metrics.decode(), srv.proc.poll() is None)


def serve(workers: int | None, kind: str, queue: int | None = None,
          admission_wait_ms: float | None = None) -> Server:
    env = {"RODFORCE_WORKER_KIND": kind}
    if queue is not None:
        env["RODFORCE_QUEUE_SIZE"] = str(queue)
    if admission_wait_ms is not None:
        env["RODFORCE_ADMISSION_WAIT_MS"] = f"{admission_wait_ms:g}"
    return Server(workers=workers, env=env, ready_timeout_s=300.0)


# -- reports ------------------------------------------------------------------------------
def header(argv: list[str]) -> None:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                             capture_output=True, text=True, timeout=10).stdout.strip()
        if subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True,
                          text=True, timeout=10).stdout.strip():
            rev += " (with uncommitted changes)"
    except OSError:
        rev = "?"
    print("# Load on loopback (benchmarks/load.py)")
    print()
    print(f"- date: {datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')}")
    print(f"- command: `python benchmarks/load.py {' '.join(argv)}`")
    print(f"- machine: {os.cpu_count()} logical cores; load average before the run "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} (a shared machine: other jobs "
          f"take cores, so every figure here is noisy); git {rev}")
    print()


def mixed_report(r: Run, ready: dict, clients: int, frames: int) -> bool:
    load = r.load
    bad_status = {k: v for k, v in load.statuses.items()
                  if not (k[1] in (200, 503) and k[0] != "invalid"
                          or k == ("invalid", 422) or k == ("invalid", 503))}
    health_bad = [s for s, _ in load.health if s != 200]
    flat, first, growth = r.flat
    queue_full = next((ln.split()[-1] for ln in r.metrics.splitlines()
                       if ln.startswith('rodforce_rejections_total{reason="queue_full"}')), "0")
    ok = not bad_status and not load.errors and not health_bad and flat and r.alive
    n503 = load.count(503)
    print("## Mixed load")
    print()
    print(f"{clients} clients against {ready['workers']} solver workers "
          f"({ready.get('worker_kind', 'threads')}, queue {ready['queue_size']}) on "
          f"127.0.0.1, until {frames} frames were answered; mix "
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
    print(f"- wall time {r.wall:.1f} s; {load.answered / r.wall:.1f} answered frames/s; "
          f"503 share {n503 / max(sum(load.statuses.values()), 1):.1%} "
          f"(server counted {queue_full} queue_full rejections)")
    print(f"- replies by kind: {by_kind}")
    print(f"- unexpected replies: {bad_status or 'none'}; connection errors: "
          f"{len(load.errors)}{' ' + load.errors[0] if load.errors else ''}")
    print(f"- /healthz: {len(hl)} polls, {len(health_bad)} not 200, p50 "
          f"{percentiles(hl)[0]:.1f} ms, max {max(hl) if hl else float('nan'):.1f} ms")
    print(f"- server RSS with its worker processes: {r.rss_ready / 1024:.1f} MB when ready, "
          f"{first / 1024:.1f} MB after the first tenth, {r.rss_end / 1024:.1f} MB at the "
          f"end (growth {growth / 1024:+.1f} MB: {'flat' if flat else 'GROWING'})")
    print("- RSS by answered frames: " + ", ".join(
        f"{n}: {kb / 1024:.1f} MB" for n, kb in load.rss))
    print(f"- server alive at the end: {r.alive}")
    print(f"- result: {'PASS' if ok else 'FAIL'}")
    print()
    return ok


@dataclass
class Totals:
    """The rounds of one setup on one mix, summed."""

    ok: int = 0  # 200 replies
    n503: int = 0
    others: int = 0  # any other reply, and connection errors
    wall: float = 0.0
    cpu_main: float = 0.0
    cpu_workers: float = 0.0
    cpu_here: float = 0.0
    latency: list = field(default_factory=list)
    alive: bool = True

    def add(self, r: Run) -> None:
        self.ok += r.load.count(200)
        self.n503 += r.load.count(503)
        self.others += sum(v for (_, st), v in r.load.statuses.items()
                           if st not in (200, 503)) + len(r.load.errors)
        self.wall += r.wall
        self.cpu_main += r.cpu_main
        self.cpu_workers += r.cpu_workers
        self.cpu_here += r.cpu_here
        self.latency += r.load.latency[200]
        self.alive &= r.alive

    @property
    def fps(self) -> float:
        return self.ok / self.wall

    def cpu(self) -> str:
        """CPU per 200 reply (ms): main | workers | clients, as table cells."""
        n = max(self.ok, 1)
        return (f"{self.cpu_main / n * 1e3:.2f} | {self.cpu_workers / n * 1e3:.2f} | "
                f"{self.cpu_here / n * 1e3:.2f}")


def rounds(servers: dict, mixes: list[str], frames: int, clients: int, timeout: float,
           backoff_s: float, n_rounds: int, bodies) -> tuple[dict, dict]:
    """Each server, each mix, in ``n_rounds`` interleaved rounds of ``frames / n_rounds``
    frames (so that a change in the machine's load over the minutes hits every setup
    alike): the totals by (setup, mix), and each server's memory after each round."""
    totals = {(key, mix): Totals() for key in servers for mix in mixes}
    memory: dict = {key: [tree_rss_kb(srv.pid)] for key, srv in servers.items()}
    per = max(frames // n_rounds, 1)
    for _ in range(n_rounds):
        for mix in mixes:
            for key, srv in servers.items():
                totals[key, mix].add(run(srv, bodies, ((mix, 1.0),), per, clients, timeout,
                                         backoff_s))
        for key, srv in servers.items():
            memory[key].append(tree_rss_kb(srv.pid))
    return totals, memory


def flat(samples: list[int]) -> tuple[bool, str]:
    """Memory flat: the end within 10 % (or 20 MB) of the sample after the first round."""
    first, end = samples[1], samples[-1]
    ok = end - first <= max(RSS_TOLERANCE[0] * first, RSS_TOLERANCE[1])
    return ok, (f"{samples[0] / 1024:.0f} MB ready, {first / 1024:.0f} after the first round, "
                f"{end / 1024:.0f} at the end ({(end - first) / 1024:+.1f} MB: "
                f"{'flat' if ok else 'GROWING'})")


def main_breakdown(bodies, mix: str, n: int = 40) -> dict[str, float]:
    """What the main process does per frame of ``mix`` besides HTTP, timed here on the
    same bodies (ms each): pickling the body's bytes to a worker (``/v1/estimate`` hands
    them over unread, app.direct) and the worker's reply (its JSON) back; and, to take
    them out of the app's time, reading the JSON and validating the request, which the
    worker does."""
    import logging

    from rodforce.app import worker
    from rodforce.app.jsonio import loads
    from rodforce.app.schemas import EstimateRequest
    from rodforce.app.service import Service
    from rodforce.app.settings import Settings

    svc = Service(Settings(workers=1), logging.getLogger("load"))
    raws = bodies[mix][:n]

    def each(fn, items) -> tuple[list, float]:
        """``fn`` on every item, and its ms per item: the median of 5 passes (the
        machine's noise)."""
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            out = [fn(x) for x in items]
            times.append((time.perf_counter() - t0) / len(items) * 1e3)
        return out, float(np.median(times))

    objs, t_parse = each(loads, raws)
    _, t_validate = each(EstimateRequest.model_validate, objs)
    _, t_send = each(lambda b: pickle.loads(pickle.dumps((worker.solve_raw, b))), raws)
    outs = [svc.estimate_body(b) for b in objs[:8]]
    replies = [worker.Reply(value=worker.outcome_state(o), frames=[("estimate", "ok", 1)],
                            solves=[("estimate", o.method, o.solve_ms / 1e3)]) for o in outs]
    _, t_back = each(lambda r: pickle.loads(pickle.dumps(r)), replies)
    svc.pool.shutdown()
    return {"read JSON": t_parse, "validate": t_validate,
            "body to worker (pickle)": t_send, "reply back (pickle)": t_back}


def ceiling(t: Totals, n: int, cores: float) -> float:
    """The most ``n`` worker processes can give relative to 1, from the CPU per frame of
    ``t``: one process is bound by its solves (one core's worth, at most ``cores``), n by
    the cores, which the main process and the clients share with the workers."""
    per = max(t.ok, 1)
    worker = t.cpu_workers / per
    total = (t.cpu_main + t.cpu_workers + t.cpu_here) / per
    return min(n / worker, cores / total) / min(1 / worker, cores / total)


def setup_name(kind: str, n: int) -> str:
    noun = {"threads": "thread", "processes": "process"}[kind] if n == 1 else kind
    return f"{n} {noun}"


def compare(counts: list[int], mixes: list[str], frames: int, timeout: float,
            n_rounds: int, bodies) -> bool:
    """Threads with max(counts) workers and processes with each count, side by side."""
    clients = 2 * max(counts)
    setups = [("threads", max(counts)), *(("processes", n) for n in counts)]
    with contextlib.ExitStack() as stack:
        servers = {s: stack.enter_context(serve(s[1], s[0], queue=clients)) for s in setups}
        machine = parallelism()
        totals, memory = rounds(servers, mixes, frames, clients, timeout, BACKOFF_S,
                                n_rounds, bodies)
        machine = (machine + parallelism()) / 2
    ok = True
    print(f"## Worker processes: frames/s by backend ({clients} clients, queue {clients}: "
          f"no 503; {frames} frames a setup and mix, in {n_rounds} interleaved rounds)")
    print()
    print(f"The machine gave 2 busy processes {machine:.2f} x the work of 1 (a pure-Python "
          "loop, the mean of before and after the runs; 2.00 with two free cores): what it "
          "allowed at those moments, not a bound over the runs.")
    print()
    top = max(counts)
    for mix in mixes:
        base = totals.get((("processes", 1), mix))
        print(f"### every frame `{mix}`")
        print()
        print("| backend | frames | frames/s | vs 1 process | 200 p50 / p95 ms | other "
              "replies, errors | main CPU ms/frame | workers CPU ms/frame | clients CPU "
              "ms/frame |")
        print("|---|---|---|---|---|---|---|---|---|")
        for key in setups:
            t = totals[key, mix]
            p = percentiles(t.latency)
            speed = f"{t.fps / base.fps:.2f} x" if base else ""
            print(f"| {setup_name(*key)} | {t.ok} | {t.fps:.1f} | {speed} | {p[0]:.1f} / "
                  f"{p[1]:.1f} | {t.others + t.n503} | {t.cpu()} |")
            ok &= t.others + t.n503 == 0 and t.alive
        if base and top > 1:
            t = totals[("processes", top), mix]
            need, got = TARGET_SPEEDUP * top, t.fps / base.fps
            ok &= got >= need
            print()
            print(f"{top} processes: {got:.2f} x the frames/s of 1 (target ≥ {need:.2f} x): "
                  f"{'met' if got >= need else 'MISSED'}. About the most {top} processes "
                  f"could give over 1 with this table's CPU per frame, the main process and "
                  f"the clients sharing the cores: {ceiling(t, top, 2.0):.2f} x on 2 free "
                  "cores (an estimate: the CPU per frame moves with the load).")
        print()
    print("CPU per answered frame: main = the server's process (HTTP, reading the JSON, "
          "handing the body to a worker and back; with threads also the solves); workers "
          "= its worker processes (validating the body, the solve, the reply rendered and "
          "written as JSON); clients = this "
          "benchmark's threads, on the same cores.")
    print()
    print(f"Where the main process's CPU per frame goes with {top} worker processes "
          "(ms; the parts timed in this process after the runs, on the same bodies):")
    print()
    hand = handover_ms()
    for mix in mixes:
        parts = main_breakdown(bodies, mix)
        # The app's time on a frame the worker refuses (MAX_NODES, after validating it),
        # without reading and validating it: the worker's part (app.direct).
        app = (asgi_ms(bodies[mix][0], 422, {"workers": 1, "max_nodes": 100})
               - parts["read JSON"] - parts["validate"])
        measured = totals[("processes", top), mix]
        cpu = measured.cpu_main / max(measured.ok, 1) * 1e3
        known = app + parts["body to worker (pickle)"] + parts["reply back (pickle)"] + hand
        print(f"- `{mix}`: {cpu:.2f} measured. The app around the solve {app:.2f} (ASGI: "
              f"the middleware's request log and metrics; timed on a frame refused by "
              f"MAX_NODES, less reading the JSON, {parts['read JSON']:.2f}, and validating "
              f"it, {parts['validate']:.2f}, which the worker does); pickling the "
              f"body's bytes {parts['body to worker (pickle)']:.2f} and the worker's reply "
              f"{parts['reply back (pickle)']:.2f}; handing a job to a worker process and "
              f"back {hand:.2f} (a trivial job). "
              f"Sum {known:.2f}; the rest, {cpu - known:.2f}, is uvicorn (parsing, the "
              "socket) and what running on shared, busy cores adds to every step.")
    print()
    print("Memory (RSS of the server and its children) over each server's "
          f"{frames * len(mixes)} frames:")
    print()
    for key in setups:
        good, text = flat(memory[key])
        ok &= good
        print(f"- {setup_name(*key)}: {text}")
    print()
    return ok


def asgi_ms(body: bytes, status: int, settings_kw: dict, hold: bool = False,
            n: int = 300) -> float:
    """The ASGI app's own time for one ``POST /v1/estimate`` of ``body`` (ms), called in
    this process (no uvicorn, no socket): routing, the middleware (its request log line
    written to /dev/null, its metrics), and whatever the request reaches, expected to end
    in ``status``. ``hold``: every worker busy (the 503 of a full service)."""
    import asyncio
    import logging

    from rodforce.app.jsonlog import JsonFormatter
    from rodforce.app.main import create_app
    from rodforce.app.settings import Settings

    app = create_app(Settings(**settings_kw))  # no lifespan: nothing warms or spawns
    svc = app.state.service
    svc.ready.set()
    log = logging.getLogger("rodforce")
    saved = log.handlers[:]
    sink = open(os.devnull, "w")  # noqa: SIM115
    null = logging.StreamHandler(sink)
    null.setFormatter(JsonFormatter())
    log.handlers[:] = [null]
    gate = threading.Event()
    held = svc.pool.submit(gate.wait, 60) if hold else None
    scope = {"type": "http", "method": "POST", "path": "/v1/estimate", "raw_path":
             b"/v1/estimate", "query_string": b"", "root_path": "", "scheme": "http",
             "http_version": "1.1", "server": ("127.0.0.1", 8000),
             "client": ("127.0.0.1", 1), "headers": [
                 (b"host", b"127.0.0.1"), (b"content-type", b"application/json"),
                 (b"content-length", str(len(body)).encode())]}

    async def receive():
        return {"type": "http.request", "body": body, "more_body": False}

    statuses = []

    async def send(message):
        if message["type"] == "http.response.start":
            statuses.append(message["status"])

    async def go() -> float:
        for _ in range(30):  # warm
            await app(dict(scope), receive, send)
        times = []
        for _ in range(3):  # the best of 3 passes: the machine's noise
            t0 = time.perf_counter()
            for _ in range(n // 3):
                await app(dict(scope), receive, send)
            times.append((time.perf_counter() - t0) / (n // 3) * 1e3)
        return min(times)

    try:
        ms = asyncio.run(go())
    finally:
        gate.set()
        if held is not None:
            held.result(timeout=10)
        svc.pool.shutdown()
        log.handlers[:] = saved
        sink.close()
    assert set(statuses) == {status}, set(statuses)
    return ms


def _info() -> dict:
    return {"pid": os.getpid()}


def handover_ms(jobs: int = 1000) -> float:
    """This process's CPU (ms) per trivial job handed to a worker process and back
    through the service's pool, 4 in flight: pickling, the pipe, the reader thread, the
    wake-up of the event loop."""
    import asyncio

    from rodforce.app.pool import ProcessSpec, SolverPool

    pool = SolverPool(1, 4)
    pool.start_processes(ProcessSpec(warm=_info))

    async def client(k: int) -> None:
        for _ in range(k):
            await pool.run(os.getpid, in_process=True)

    async def go() -> None:
        await asyncio.gather(*(client(jobs // 4) for _ in range(4)))

    try:
        asyncio.run(go())  # warm
        t0 = sum(os.times()[:2])
        asyncio.run(go())
        return (sum(os.times()[:2]) - t0) / (jobs // 4 * 4) * 1e3
    finally:
        pool.shutdown()


def storm(workers: int | None, mixes: list[str], frames: int, timeout: float,
          n_rounds: int, bodies) -> bool:
    """Clients that retry each 503 at once, against the default queue and a long one."""
    # (queue, admission wait): a queue with room for every client (no 503: the calm
    # reference), the defaults, and the defaults without the admission wait (every 503
    # at once, as before app.admission).
    setups = {"long": (STORM_CLIENTS, None), "default": (None, None),
              "default, no wait": (None, 0.0)}
    with contextlib.ExitStack() as stack:
        servers = {k: stack.enter_context(serve(workers, "processes", queue=q,
                                                admission_wait_ms=w))
                   for k, (q, w) in setups.items()}
        ready = {k: json.loads(request(srv.connect(), "GET", "/readyz")[1])
                 for k, srv in servers.items()}
        totals, memory = rounds(servers, mixes, frames, STORM_CLIENTS, timeout, 0.0,
                                n_rounds, bodies)
    ok = True
    print(f"## Retry storm ({STORM_CLIENTS} clients retrying every 503 at once, no backoff; "
          f"{frames} frames a setup and mix, in {n_rounds} interleaved rounds)")
    print()
    print("| mix | setup | queue | admission wait ms | frames/s (200) | 503 | 503/s "
          "| 200 p50 / p95 ms | main CPU ms/frame | workers CPU ms/frame "
          "| clients CPU ms/frame | frames/s lost |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for mix in mixes:
        calm = totals["long", mix].fps
        for key in setups:
            t = totals[key, mix]
            p = percentiles(t.latency)
            lost = 1 - t.fps / calm
            if key == "default":
                ok &= lost <= STORM_LOSS
            ok &= t.others == 0 and t.alive and (key != "long" or t.n503 == 0)
            r = ready[key]
            print(f"| {mix} | {key} | {r['queue_size']} ({r['workers']} workers) | "
                  f"{r.get('admission_wait_ms', '?')} | "
                  f"{t.fps:.1f} | {t.n503} | {t.n503 / t.wall:.0f} | {p[0]:.1f} / {p[1]:.1f} "
                  f"| {t.cpu()} | {f'{lost:.1%}' if key != 'long' else ''} |")
    print()
    print(f"Target: the storm costs at most {STORM_LOSS:.0%} of the frames/s of the long "
          f"queue. Result: {'met' if ok else 'MISSED'}. Memory: "
          + "; ".join(f"{k} queue {flat(m)[1]}" for k, m in memory.items()) + ".")
    print()
    app_ms = asgi_ms(bodies[mixes[0]][0], 503, {"workers": 1, "queue_size": 0,
                                                "admission_wait_ms": 0.0}, hold=True)
    for mix, key in ((m, k) for m in mixes for k in setups if k != "long"):
        calm, hit = totals["long", mix], totals[key, mix]
        if hit.n503 < 100:  # the difference of two noisy CPU totals, over a handful
            print(f"- `{mix}`, {key}: {hit.n503} 503s, too few to measure what each costs.")
            continue
        n503 = hit.n503
        main = (hit.cpu_main / max(hit.ok, 1) - calm.cpu_main / max(calm.ok, 1)) * hit.ok
        here = (hit.cpu_here / max(hit.ok, 1) - calm.cpu_here / max(calm.ok, 1)) * hit.ok
        print(f"- `{mix}`, {key}: each 503 cost the server's main process "
              f"{main / n503 * 1e3:.2f} ms of CPU and the clients {here / n503 * 1e3:.2f} "
              f"ms (the extra CPU per frame over the long queue's, per 503), at "
              f"{hit.n503 / hit.wall:.0f} 503/s: "
              f"{main / hit.wall:.2f} and {here / hit.wall:.2f} of a core taken from the "
              "workers.")
    print(f"- of a 503's main-process time, the app itself (middleware, reply, metrics, "
          f"request log) takes {app_ms:.2f} ms, timed in this process; the rest is uvicorn "
          "(reading the request and its body, writing the reply), the socket, and busy "
          "cores.")
    print()
    return ok


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames (see the docstring)")
    ap.add_argument("--frames", type=int, default=None, help="answered frames per run")
    ap.add_argument("--clients", type=int, default=None, help="mixed run's clients (16)")
    ap.add_argument("--workers", type=int, default=None, help="server workers")
    ap.add_argument("--worker-kind", default="processes", choices=("processes", "threads"))
    ap.add_argument("--timeout", type=float, default=600.0, help="stop a run after (s)")
    ap.add_argument("--compare-workers", default=None, metavar="1,2",
                    help="frames/s with threads and with each count of processes")
    ap.add_argument("--retry-storm", action="store_true",
                    help="clients retrying each 503 at once, against a long queue")
    ap.add_argument("--mixes", default="known,global", help="for the two runs above")
    args = ap.parse_args(argv)
    bodies = build_bodies(8 if args.quick else 16)
    mixes = [m for m in args.mixes.split(",") if m]
    header(argv)
    ok = True
    if args.compare_workers or args.retry_storm:
        if args.compare_workers:
            counts = sorted({int(c) for c in args.compare_workers.split(",")})
            frames = args.frames or (600 if args.quick else 4000)
            ok &= compare(counts, mixes, frames, args.timeout, 2 if args.quick else 4,
                          bodies)
        if args.retry_storm:
            frames = args.frames or (400 if args.quick else 2000)
            ok &= storm(args.workers, mixes, frames, args.timeout, 2 if args.quick else 4,
                        bodies)
    else:
        frames = args.frames or (300 if args.quick else 2000)
        clients = args.clients or (12 if args.quick else 16)
        with serve(args.workers, args.worker_kind) as srv:
            ready = json.loads(request(srv.connect(), "GET", "/readyz")[1])
            r = run(srv, bodies, (*((m, w * (1 - INVALID_SHARE)) for m, w in MIX),
                                  ("invalid", INVALID_SHARE)),
                    frames, clients, args.timeout, BACKOFF_S, health=True)
        ok &= mixed_report(r, ready, clients, frames)
    print(f"Load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}. "
          f"Overall: {'PASS' if ok else 'FAIL'}.")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
