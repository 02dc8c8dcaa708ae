"""Injected faults: a solver that raises, returns an inaccurate or
failed answer, or runs out of time; a worker that dies; a simulator child that is
killed. Each leads to the documented fallback (``rodforce.solver.methods.estimate.fallback_chain``)
or
error, and the reply says what happened. See docs/reliability.md.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import signal
import subprocess
import sys
import threading
import time

import cvxpy as cp
import numpy as np
import pytest

from rodforce.app import isolate
from rodforce.app.schemas import EstimateRequest
from rodforce.solver.methods import estimate as est
from rodforce.solver.problem import Result
from rodforce.solver.search import relaxation
from tests.helpers import EXAMPLES, fields_of, running_app

UNKNOWN = json.loads((EXAMPLES / "frame_unknown.json").read_text())
KNOWN = json.loads((EXAMPLES / "frame_known.json").read_text())


@pytest.fixture(scope="module")
def problem():
    """The example frame (positions unknown), 266 points, with a 2 s time limit."""
    est.load_methods()
    body = json.loads(json.dumps(UNKNOWN))
    body["centerline"]["points"] = body["centerline"]["points"][::2]
    prob = EstimateRequest.model_validate(body).to_problem()
    return dataclasses.replace(prob, time_limit_ms=2000.0)


def with_method(problem, method: str, **kw):
    return dataclasses.replace(problem, method=method, **kw)


@pytest.fixture(scope="module")
def convex_answer(problem):
    return est.estimate(with_method(problem, "convex"))


def positions(result: Result) -> list[float]:
    return [round(f.s_mm, 6) for f in result.forces]


def raising(exc: BaseException):
    """A method ``(problem, model)`` or a service ``estimate_fn(problem)`` raising ``exc``."""
    def method(*args):
        raise exc
    return method


def spy(calls: list, fn):
    def method(problem, model):
        calls.append(problem)
        return fn(problem, model)
    return method


# -- the method fails: the next one answers ----------------------------------------------
@pytest.mark.parametrize("exc", [RuntimeError("no feasible support"), IndexError("bug"),
                                 np.linalg.LinAlgError("Singular matrix"),
                                 ValueError("max() arg is an empty sequence")])
def test_global_raising_falls_back_to_convex(problem, convex_answer, monkeypatch, exc):
    monkeypatch.setitem(est.METHODS, "global", raising(exc))
    res = est.estimate(with_method(problem, "global"))
    assert res.method == "convex" and res.status == "optimal"
    assert positions(res) == positions(convex_answer)  # the convex method's own answer
    assert any("'global' failed" in w and "fell back to 'convex'" in w for w in res.warnings)
    assert res.certificate["fallback"][0]["method"] == "global"
    assert type(exc).__name__ in res.certificate["fallback"][0]["reason"]


@pytest.mark.parametrize("status", ["inaccurate", "failed", "optimal_inaccurate"])
def test_global_with_a_bad_status_falls_back(problem, convex_answer, monkeypatch, status):
    real = est.METHODS["global"]

    def degraded(p, model):
        res = real(p, model)
        res.status = status
        return res

    monkeypatch.setitem(est.METHODS, "global", degraded)
    res = est.estimate(with_method(problem, "global"))
    assert res.method == "convex" and positions(res) == positions(convex_answer)
    assert f"status {status!r}" in res.certificate["fallback"][0]["reason"]


def test_nan_in_a_result_is_never_returned(problem, monkeypatch):
    real = est.METHODS["global"]

    def poisoned(p, model):
        res = real(p, model)
        res.forces[0].force_mN = np.array([np.nan, 1.0])
        return res

    monkeypatch.setitem(est.METHODS, "global", poisoned)
    res = est.estimate(with_method(problem, "global"))
    assert res.method == "convex" and est.failure_of(res) is None
    assert "non-finite" in res.certificate["fallback"][0]["reason"]


def test_paper_raising_falls_back_to_convex(problem, convex_answer, monkeypatch):
    monkeypatch.setitem(est.METHODS, "paper", raising(RuntimeError("diverged")))
    res = est.estimate(with_method(problem, "paper"))
    assert res.method == "convex" and positions(res) == positions(convex_answer)


# -- time ---------------------------------------------------------------------------------
def test_running_out_of_time_without_an_answer_falls_back_with_a_budget(problem, monkeypatch):
    def slow_then_timeout(p, model):
        time.sleep(0.3)
        raise TimeoutError("no support within the time limit")

    calls: list = []
    monkeypatch.setitem(est.METHODS, "global", slow_then_timeout)
    monkeypatch.setitem(est.METHODS, "convex", spy(calls, est.METHODS["convex"]))
    res = est.estimate(with_method(problem, "global", time_limit_ms=200.0))
    assert res.method == "convex" and res.forces
    assert "TimeoutError" in res.certificate["fallback"][0]["reason"]
    # The limit is spent; the fallback still gets its documented share of it.
    assert calls[0].time_limit_ms == pytest.approx(est.FALLBACK_SHARE * 200.0)


def test_a_time_limited_answer_is_kept_and_flagged(problem, monkeypatch):
    real, calls = est.METHODS["global"], []

    def cut(p, model):
        res = real(p, model)
        res.status = "time_limit"
        res.warnings.append("global: time limit reached; best support found so far")
        return res

    monkeypatch.setitem(est.METHODS, "global", cut)
    monkeypatch.setitem(est.METHODS, "convex", spy(calls, est.METHODS["convex"]))
    res = est.estimate(with_method(problem, "global"))
    assert res.method == "global" and res.status == "time_limit" and not calls
    assert "fallback" not in (res.certificate or {})


# -- the backend of the convex relaxation fails: the other backend ------------------------
def test_relaxation_backend_crash_retries_with_ecos(problem, convex_answer, monkeypatch):
    monkeypatch.setattr(relaxation, "_solve_direct",
                        lambda *a, **k: (_ for _ in ()).throw(RuntimeError("clarabel crashed")))
    res = est.estimate(with_method(problem, "convex"))
    assert res.method == "convex" and res.backend.startswith("cvxpy:ecos")
    assert any("fell back to 'convex' (solver 'ecos')" in w for w in res.warnings)
    assert np.allclose(positions(res), positions(convex_answer), atol=1.0)


@pytest.mark.parametrize("status", ["failed", "optimal_inaccurate"])
def test_relaxation_backend_bad_status_retries_with_ecos(problem, monkeypatch, status):
    real = relaxation._solve_direct

    def degraded(*args, **kw):
        x, _ = real(*args, **kw)
        return (None if status == "failed" else x), status

    monkeypatch.setattr(relaxation, "_solve_direct", degraded)
    res = est.estimate(with_method(problem, "convex"))
    assert res.backend.startswith("cvxpy:ecos") and res.forces
    assert res.certificate["relaxation"]["status"] == "optimal"


def test_a_chosen_backend_that_fails_falls_back_to_clarabel(problem, monkeypatch):
    def broken(comp, *a, **k):
        raise cp.SolverError("ECOS crashed")

    monkeypatch.setattr(relaxation, "_solve_socp", broken)
    res = est.estimate(with_method(problem, "convex", solver="ecos"))
    assert res.backend.startswith("clarabel") and res.forces
    assert any("(solver 'ecos') failed" in w for w in res.warnings)


# -- what is never done -------------------------------------------------------------------
def test_bad_input_is_not_retried(problem, monkeypatch):
    calls: list = []
    monkeypatch.setitem(est.METHODS, "convex", spy(calls, est.METHODS["convex"]))
    with pytest.raises(ValueError, match=r"^contacts\.max_forces:"):
        est.estimate(with_method(problem, "global", contacts=dataclasses.replace(
            problem.contacts, max_forces=4)))
    assert not calls


def test_known_is_never_a_fallback_and_has_none():
    est.load_methods()
    for method in est.METHODS:
        for solver in (None, "clarabel", "ecos", "scip"):
            chain = est.fallback_chain(method, solver)
            assert chain[0] == (method, solver)
            assert all(m != "known" for m, _ in chain[1:])
    assert est.fallback_chain("known", None) == [("known", None)]


def test_known_failing_is_an_error_not_a_search(problem, monkeypatch):
    calls: list = []
    monkeypatch.setitem(est.METHODS, "known", raising(RuntimeError("no feasible forces")))
    monkeypatch.setitem(est.METHODS, "convex", spy(calls, est.METHODS["convex"]))
    known = with_method(problem, "known", contacts=dataclasses.replace(
        problem.contacts, known_positions_mm=(47.6, 90.2)))
    with pytest.raises(RuntimeError, match="no feasible forces"):
        est.estimate(known)
    assert not calls


def test_when_every_attempt_fails_the_error_lists_them(problem, monkeypatch):
    monkeypatch.setitem(est.METHODS, "global", raising(RuntimeError("global broke")))
    monkeypatch.setitem(est.METHODS, "convex", raising(RuntimeError("convex broke")))
    with pytest.raises(RuntimeError, match="global broke") as info:
        est.estimate(with_method(problem, "global"))
    assert "convex broke" in " ".join(info.value.__notes__)
    monkeypatch.setitem(est.METHODS, "global", raising(ValueError("an internal message")))
    with pytest.raises(RuntimeError, match=r"no solver succeeded.*internal message.*convex"):
        est.estimate(with_method(problem, "global"))


# -- through the service ------------------------------------------------------------------
@pytest.fixture(scope="module")
def app():
    with running_app(workers=1, queue_size=0) as c:
        yield c


def test_the_reply_says_which_method_answered_and_the_log_why(app, monkeypatch):
    monkeypatch.setitem(est.METHODS, "global", raising(IndexError("list index out of range")))
    seen: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = seen.append
    log = app.app.state.service.log
    log.addHandler(handler)
    try:
        r = app.post("/v1/estimate", json={**UNKNOWN, "method": "global"})
    finally:
        log.removeHandler(handler)
    assert r.status_code == 200, r.text[:300]
    body = r.json()
    assert body["solver"]["method"] == "convex" and body["solver"]["status"] == "optimal"
    assert any("fell back to 'convex'" in w for w in body["warnings"])
    assert body["solver"]["certificate"]["fallback"][0]["method"] == "global"
    rec = next(x for x in seen if x.getMessage() == "solver fallback")
    assert rec.fallback == [{"method": "global", "solver": None, "kind": "IndexError"}]


def test_every_attempt_failing_is_a_422_naming_the_solver(app, monkeypatch):
    monkeypatch.setitem(est.METHODS, "global", raising(RuntimeError("global broke")))
    monkeypatch.setitem(est.METHODS, "convex", raising(RuntimeError("convex broke")))
    r = app.post("/v1/estimate", json={**UNKNOWN, "method": "global"})
    assert r.status_code == 422 and fields_of(r.json()) == ["solver"]
    assert r.json()["errors"][0]["type"] == "solve_failed"


@pytest.mark.parametrize("exc", [SystemExit(3), KeyboardInterrupt(), MemoryError()])
def test_a_dying_solve_does_not_take_the_service_down(app, monkeypatch, exc):
    svc = app.app.state.service
    monkeypatch.setattr(svc, "estimate_fn", raising(exc))
    r = app.post("/v1/estimate", json=KNOWN)
    assert r.status_code == 500 and r.json()["error"] == "internal_error"
    assert type(exc).__name__ not in r.text  # nothing internal leaks
    monkeypatch.undo()
    assert app.get("/healthz").status_code == 200
    assert app.post("/v1/estimate", json=KNOWN).status_code == 200


def test_a_killed_simulator_child_is_a_422_and_the_next_one_runs(app, monkeypatch):
    real = subprocess.run
    suicide = [sys.executable, "-c", f"import os; os.kill(os.getpid(), {int(signal.SIGKILL)})"]
    monkeypatch.setattr(isolate.subprocess, "run", lambda argv, **kw: real(suicide, **kw))
    spec = {"loads": [{"s_mm": 20, "normal_mN": 30}], "n_nodes": 11}
    r = app.post("/v1/simulate", json=spec)
    assert r.status_code == 422 and fields_of(r.json()) == ["rod"]
    assert "exit -9" in r.json()["message"]
    monkeypatch.undo()
    r = app.post("/v1/simulate", json=spec)
    assert r.status_code == 200 and r.json()["converged"]


def test_a_simulator_that_cannot_start_is_a_503_not_a_500(app, monkeypatch):
    monkeypatch.setattr(isolate.sys, "executable", "/nonexistent/python")
    r = app.post("/v1/simulate", json={"loads": [{"s_mm": 20, "normal_mN": 30}], "n_nodes": 11})
    assert r.status_code == 503 and r.json()["error"] == "simulator_unavailable"
    assert r.headers["retry-after"] and "/nonexistent" not in r.text
    monkeypatch.undo()
    assert app.post("/v1/estimate", json=KNOWN).status_code == 200


def test_a_stuck_worker_gives_503_while_health_stays_green(app, monkeypatch):
    svc, gate = app.app.state.service, threading.Event()
    real = svc.estimate_fn
    monkeypatch.setattr(svc, "estimate_fn", lambda p: gate.wait(30) and real(p))
    stuck: dict = {}
    first = threading.Thread(target=lambda: stuck.update(r=app.post("/v1/estimate", json=KNOWN)))
    first.start()
    try:
        t0 = time.monotonic()
        while svc.pool.running == 0:
            assert time.monotonic() - t0 < 10
            time.sleep(0.01)
        t0 = time.perf_counter()
        r = app.post("/v1/estimate", json=KNOWN)
        assert r.status_code == 503 and r.headers["retry-after"]
        for path in ("/healthz", "/readyz", "/metrics"):
            assert app.get(path).status_code == 200, path
        # refused at once, not queued behind the stuck solve (released after 30 s); the
        # margin holds on a loaded machine
        assert time.perf_counter() - t0 < 15.0
    finally:
        gate.set()
        first.join(30)
    assert stuck["r"].status_code == 200


def test_overload_is_refused_before_the_body_is_parsed(app):
    """A full pool answers 503 without parsing the frame (the event loop's time and the
    GIL stay with the solves): a malformed body gets the 503, not its 422."""
    svc, gate = app.app.state.service, threading.Event()
    blocker = svc.pool.submit(gate.wait, 30)
    try:
        for body in (b"{not json", json.dumps(KNOWN).encode()):
            r = app.post("/v1/estimate", content=body,
                         headers={"Content-Type": "application/json"})
            assert r.status_code == 503 and r.json()["error"] == "overloaded"
        r = app.post("/v1/simulate", json={"n_nodes": 11})
        assert r.status_code == 503
    finally:
        gate.set()
        blocker.result(timeout=10)
    assert app.post("/v1/estimate", content=b"{not json",
                    headers={"Content-Type": "application/json"}).status_code == 422
