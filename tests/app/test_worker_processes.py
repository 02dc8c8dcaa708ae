"""A process-backed service (``worker_kind="processes"``) through HTTP: the same replies
as the thread backend, one admission for every solve, metrics counted in the main
process, readiness after every worker process's warm-up, and a killed worker process
replaced while the service goes on.

One app for the module: starting its two worker processes (imports and a solve per
method each) takes several seconds on the 2-core development machine.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import threading
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import pytest
from fastapi.testclient import TestClient

from rodforce.app import worker
from rodforce.app.main import create_app
from rodforce.app.settings import Settings
from tests.helpers import EXAMPLES, live_server, wait_ready

pytestmark = pytest.mark.slow  # worker processes: seconds each to start


def _gated_warm(gate: str, settings: Settings, example: dict | None) -> dict:
    """The worker processes' warm-up, held until the file ``gate`` exists."""
    while not os.path.exists(gate):
        time.sleep(0.02)
    return worker.warm_up(settings, example)


def _hold(gate: str) -> int:
    """A process job that holds its worker until the file ``gate`` exists."""
    while not os.path.exists(gate):
        time.sleep(0.01)
    return os.getpid()


def _until(cond, timeout_s: float = 120.0, what: str = "condition"):
    t0 = time.monotonic()
    while not (value := cond()):
        assert time.monotonic() - t0 < timeout_s, f"timed out waiting for {what}"
        time.sleep(0.01)
    return value


def _cpu_ticks(pid: int) -> int:
    """User plus system CPU time of process ``pid`` in clock ticks (/proc/pid/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])


def _metric(client: TestClient, name: str) -> float:
    """The value of one sample of ``/metrics`` (0 when absent)."""
    for line in client.get("/metrics").text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[-1])
    return 0.0


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie (one whose parent has not reaped it yet)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


@pytest.fixture(scope="module")
def procs(tmp_path_factory):
    """2 worker processes, queue 1 (3 slots); their warm-up held at a gate until this
    process has warmed, so that readiness is seen waiting for them."""
    gate = tmp_path_factory.mktemp("gate") / "open"
    real = worker.process_spec

    def spec(settings, example):
        s = real(settings, example)
        return dataclasses.replace(s, warm=_gated_warm, warm_args=(str(gate), *s.warm_args))

    settings = Settings(workers=2, queue_size=1, worker_kind="processes",
                        example_file=EXAMPLES / "frame_known.json")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(worker, "process_spec", spec)
        with TestClient(create_app(settings)) as client:
            svc = client.app.state.service
            held = _until(lambda: (r := client.get("/readyz")).json().get("waiting_for")
                          == "worker processes" and r, what="this process's warm-up")
            time.sleep(0.3)  # the processes sit at the gate: readiness still waits
            still = client.get("/readyz")
            gate.touch()
            wait_ready(client, timeout_s=180)
            yield SimpleNamespace(client=client, svc=svc, held=held, still=still)


def test_ready_only_once_every_worker_process_is_warm(procs):
    for r in (procs.held, procs.still):
        assert r.status_code == 503 and r.headers["retry-after"] == "1"
        assert r.json() == {"status": "warming_up", "error": None,
                            "waiting_for": "worker processes"}
    ready = procs.client.get("/readyz").json()
    assert ready["status"] == "ready" and ready["worker_kind"] == "processes"
    pids = [p["pid"] for p in ready["processes"]]
    assert len(set(pids)) == 2 and os.getpid() not in pids and all(map(_alive, pids))
    assert all(p["ready"] for p in ready["processes"])
    # each ran its warm-up (imports and one solve per method on the example) first
    assert [w["pid"] for w in procs.svc.processes] == pids
    assert all(w["error"] is None and w["warmup_ms"] > 0 for w in procs.svc.processes)


def _numbers(obj, path: str = "") -> dict[str, float]:
    if isinstance(obj, dict):
        return {k: v for key, val in obj.items() for k, v in _numbers(val, f"{path}.{key}")
                .items()}
    if isinstance(obj, list):
        return {k: v for i, val in enumerate(obj) for k, v in _numbers(val, f"{path}[{i}]")
                .items()}
    if isinstance(obj, bool) or not isinstance(obj, int | float):
        return {}
    return {path: float(obj)}


def _same(a: dict, b: dict, tol: float = 1e-9) -> None:
    na, nb = _numbers(a), _numbers(b)
    assert na.keys() == nb.keys()
    far = {k: (na[k], nb[k]) for k in na if abs(na[k] - nb[k]) > tol}
    assert not far, far


def test_replies_are_the_thread_backends(procs, client, known, unknown):
    """/v1/estimate (known and global), a batch and a sequence: the same forces and fit
    from a worker process as from a thread."""
    bodies = [known, {**unknown, "method": "global"}]
    for body in bodies:
        a = procs.client.post("/v1/estimate", json=body)
        b = client.post("/v1/estimate", json=body)
        assert a.status_code == b.status_code == 200, a.json()
        assert a.json()["solver"]["method"] == body["method"]
        _same(a.json()["forces"], b.json()["forces"])
        _same(a.json()["fit"], b.json()["fit"])
    batch = {"frames": [{"centerline": known["centerline"], "id": "a"},
                        {"centerline": {"points": [[0, 0]] * 3}, "id": "bad"}],
             "contacts": known["contacts"], "instrument": known["instrument"],
             "method": "known"}
    a, b = (c.post("/v1/estimate/batch", json=batch).json() for c in (procs.client, client))
    assert (a["succeeded"], a["failed"]) == (b["succeeded"], b["failed"]) == (1, 1)
    assert a["results"][1]["error"]["errors"] == b["results"][1]["error"]["errors"]
    _same(a["results"][0]["result"]["forces"], b["results"][0]["result"]["forces"])
    seq = json.loads((EXAMPLES / "sequence.json").read_text())
    a, b = (c.post("/v1/estimate/sequence", json=seq).json() for c in (procs.client, client))
    assert len(a["frames"]) == len(seq["frames"]) and a["tracks"] == b["tracks"]
    for fa, fb in zip(a["frames"], b["frames"], strict=True):
        _same(fa["forces"], fb["forces"])


def test_a_request_error_raised_in_a_worker_process_is_the_same_422(procs, client):
    """Raised by the solver inside ``run_sequence``: a window too large for its grid."""
    seq = json.loads((EXAMPLES / "sequence.json").read_text())
    seq["tracking"] = {**seq["tracking"], "window_frames": 64}
    seq["contacts"] = {**seq["contacts"], "grid_spacing_mm": 0.25}
    a, b = (c.post("/v1/estimate/sequence", json=seq) for c in (procs.client, client))
    assert a.status_code == b.status_code == 422
    assert [e["field"] for e in a.json()["errors"]] == ["tracking.window_frames"]
    assert a.json()["errors"] == b.json()["errors"]


@pytest.mark.parametrize("body", [b'{"centerline": ', b"[1, 2]", b'{"centerline": {}}'])
def test_a_body_the_worker_process_refuses_gets_the_same_422(procs, client, body):
    """Parsed in the worker process (app.direct); a body that does not parse there is
    answered by the route in this process."""
    headers = {"Content-Type": "application/json", "X-Request-ID": "same"}
    a, b = (c.post("/v1/estimate", content=body, headers=headers) for c in (procs.client, client))
    assert a.status_code == b.status_code == 422
    assert a.content == b.content


def test_metrics_are_counted_in_the_main_process(procs, known):
    c = procs.client
    names = ('rodforce_frames_total{kind="estimate",outcome="ok"}',
             'rodforce_frames_total{kind="estimate",outcome="invalid"}',
             'rodforce_solver_duration_seconds_count{kind="estimate",method="known"}',
             "rodforce_queue_wait_seconds_count")
    before = [_metric(c, n) for n in names]
    assert c.post("/v1/estimate", json=known).status_code == 200
    batch = {"frames": [{"centerline": known["centerline"]},
                        {"centerline": {"points": [[0, 0]] * 3}}],
             "contacts": known["contacts"], "instrument": known["instrument"]}
    assert c.post("/v1/estimate/batch", json=batch).json()["succeeded"] == 1
    after = [_metric(c, n) for n in names]
    assert [a - b for a, b in zip(after, before, strict=True)] == [2, 1, 2, 2]


def test_admission_counts_every_solve_against_one_set_of_slots(procs, known, tmp_path):
    """2 workers and a queue of 1: a job held in a worker process, one on a thread and
    one waiting fill the service; estimates and batches get 503 until they finish."""
    c, svc = procs.client, procs.svc
    gate, thread_gate = tmp_path / "go", threading.Event()
    full0 = _metric(c, 'rodforce_rejections_total{reason="queue_full"}')
    held = [svc.pool.submit(_hold, str(gate), in_process=True),
            svc.pool.submit(thread_gate.wait, 30),
            svc.pool.submit(_hold, str(gate), in_process=True)]
    try:
        _until(lambda: (svc.pool.running, svc.pool.queued) == (2, 1), what="the jobs")
        assert [p["busy"] for p in svc.pool.processes()].count(True) == 1
        r = c.post("/v1/estimate", json=known)
        assert r.status_code == 503 and r.json()["error"] == "overloaded"
        assert r.headers["retry-after"] == "1"
        r = c.post("/v1/estimate/batch", json={"frames": [{"centerline": known["centerline"]}],
                                               "contacts": known["contacts"],
                                               "instrument": known["instrument"]})
        assert r.status_code == 503
        assert _metric(c, 'rodforce_rejections_total{reason="queue_full"}') == full0 + 2
        assert _metric(c, "rodforce_solves_running") == 2
        assert _metric(c, "rodforce_solves_queued") == 1
    finally:
        gate.touch()
        thread_gate.set()
    pids = {held[0].result(timeout=30), held[2].result(timeout=30)}
    assert held[1].result(timeout=30) is True
    assert pids <= {p["pid"] for p in svc.pool.processes()} and os.getpid() not in pids
    assert c.post("/v1/estimate", json=known).status_code == 200


def test_a_substituted_solver_runs_on_a_thread_of_this_process(procs, known):
    svc = procs.svc
    real, seen = svc.estimate_fn, []
    svc.estimate_fn = lambda problem: seen.append(os.getpid()) or real(problem)
    try:
        assert not svc.in_processes
        assert procs.client.post("/v1/estimate", json=known).status_code == 200
    finally:
        svc.estimate_fn = real
    assert seen == [os.getpid()] and svc.in_processes


def test_a_killed_worker_process_is_replaced_and_the_service_goes_on(procs, known):
    """Killed while idle: nobody notices. Killed during a batch: that request gets a 503
    naming what happened (no traceback), later ones are answered, and each seat gets a
    new, warm process."""
    c, svc = procs.client, procs.svc
    restarts0 = _metric(c, "rodforce_worker_restarts_total")
    idle = svc.pool.processes()[0]["pid"]
    os.kill(idle, signal.SIGKILL)
    _until(lambda: not _alive(idle), 30, "the killed process to be reaped")
    for _ in range(3):
        assert c.post("/v1/estimate", json=known).status_code == 200

    frames = [{"centerline": known["centerline"]}] * 150
    batch = {"frames": frames, "contacts": known["contacts"],
             "instrument": known["instrument"], "method": "known"}
    with ThreadPoolExecutor(1) as ex:
        reply = ex.submit(c.post, "/v1/estimate/batch", json=batch)
        busy = _until(lambda: [p["pid"] for p in svc.pool.processes() if p["busy"]], 60,
                      "the batch to be given a worker process")[0]
        # A seat is busy from the moment the job is given to it, before the job has
        # reached its process (a job whose process dies before then is requeued, not
        # lost): kill it once it has solved in there for a while.
        cpu0 = _cpu_ticks(busy)
        _until(lambda: _cpu_ticks(busy) - cpu0 >= 20, 60, "the batch to run in the process")
        os.kill(busy, signal.SIGKILL)
        r = reply.result(timeout=60)
    assert r.status_code == 503 and r.headers["retry-after"] == "1"
    body = r.json()
    assert body["error"] == "worker_lost" and "Traceback" not in r.text
    assert body["message"].startswith("estimate/batch: the solver process handling this "
                                      "request ended before it answered")
    assert c.post("/v1/estimate", json=known).status_code == 200  # waits for a new process
    assert _metric(c, "rodforce_worker_restarts_total") == restarts0 + 2
    procs_now = _until(lambda: (p := svc.pool.processes()) and all(x["ready"] for x in p)
                       and p, 180, "both seats to have warm processes")
    pids = {p["pid"] for p in procs_now}
    assert len(pids) == 2 and not pids & {idle, busy} and all(map(_alive, pids))
    assert c.get("/readyz").status_code == 200


def test_a_service_without_its_process_side_solves_on_threads(caplog):
    """A Service built without app.main (which gives it ``svc.worker``) and asked for
    processes warns and stays on threads instead of failing to start."""
    import logging

    from rodforce.app.service import Service

    svc = Service(Settings(workers=1, worker_kind="processes"), logging.getLogger("test"))
    try:
        with caplog.at_level(logging.WARNING, logger="test"):
            svc.warm_up()
        assert svc.ready.is_set() and not svc.pool.has_processes and not svc.in_processes
        assert "no process side" in caplog.text
    finally:
        svc.pool.shutdown()


def test_sigterm_stops_the_worker_processes_and_the_log_stays_json(tmp_path):
    """``rodforce serve`` stopped by SIGTERM (as a container is): its worker processes end
    with it, and every line on stderr is JSON (multiprocessing says nothing of its own)."""
    env = {**os.environ, "RODFORCE_WORKERS": "2", "RODFORCE_WORKER_KIND": "processes",
           "RODFORCE_EXAMPLE_FILE": str(EXAMPLES / "frame_known.json")}
    serve = str(Path(sys.executable).parent / "rodforce")
    with live_server(lambda port: [serve, "serve", "--port", str(port)], env, tmp_path,
                     tmp_path) as srv:
        with urllib.request.urlopen(f"{srv.base}/readyz", timeout=10) as r:
            pids = [p["pid"] for p in json.loads(r.read())["processes"]]
        assert len(pids) == 2 and all(map(_alive, pids))
        srv.proc.terminate()
        srv.proc.wait(30)
    for pid in pids:
        _until(lambda pid=pid: not _alive(pid), 15, f"worker process {pid} to end")
    text = (tmp_path / "stderr").read_text()
    assert "Application shutdown complete." in text
    for line in text.splitlines():
        if line.strip():
            json.loads(line)  # a plain-text line (a warning, a traceback) fails here
