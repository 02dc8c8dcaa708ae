"""What the routes share: settings, solver pool, metrics, readiness, and the solve calls.

No maths here: requests are turned into solver inputs by ``app.schemas``, limits are
checked against the settings, and the solver is called on a worker (a worker process,
:mod:`rodforce.app.worker`, or a thread of this one). Every failure of a frame becomes an
:class:`app.errors.ApiError` with the field named.

Where each solve runs, with ``worker_kind="processes"``: ``/v1/estimate`` (its bytes, with
:mod:`rodforce.app.direct`),
``/v1/estimate/batch`` and ``/v1/estimate/sequence`` in the worker processes
(:meth:`Service.solve_one`, :meth:`Service.solve_batch`, :meth:`Service.solve_sequence`);
a stream's frames (its tracker lives in this process for the stream's life), calibration
and simulation on threads of this process. All take the same ``workers + queue_size``
slots. A substituted ``estimate_fn`` (a test's slow or failing solver) lives in this
process only, so while one is set those three run on threads too.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from prometheus_client import Counter
from pydantic import ValidationError

from rodforce.app import errors, jsonio
from rodforce.app.admission import Waiters
from rodforce.app.errors import ApiError
from rodforce.app.jsonio import reply_bytes
from rodforce.app.metrics import Metrics
from rodforce.app.pool import PoolClosed, QueueFull, SolverPool, WorkerLost, WorkerStartFailed
from rodforce.app.render import estimate_response
from rodforce.app.schemas import BatchRequest, EstimateRequest
from rodforce.app.sequence_schemas import SequenceRequest
from rodforce.app.sequences import run_sequence
from rodforce.app.settings import Settings
from rodforce.errors import SOLVE_FAILURES, InputError
from rodforce.solver.methods import estimate as est
from rodforce.solver.problem import Problem


@dataclass
class FrameOutcome:
    """One solved (or failed) frame: the response body, or the error."""

    response: dict | None = None
    error: ApiError | None = None
    solve_ms: float = 0.0
    method: str = ""
    content: bytes | None = None  # the response as JSON (``/v1/estimate``'s worker writes it)
    nodes: int = 0  # the centerline's points (0 when the request was refused unread)


def all_finite(obj) -> bool:
    """No NaN or infinity anywhere in a reply (nested dicts, lists, tuples)."""
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, dict):
        return all(map(all_finite, obj.values()))
    if isinstance(obj, list | tuple):
        try:
            # A list of numbers with a finite sum has only finite members (NaN and inf
            # carry through a sum); a sum that overflows is checked member by member.
            if math.isfinite(sum(obj, 0.0)):
                return True
        except (TypeError, OverflowError):  # not all numbers; an int beyond a float
            pass
        return all(map(all_finite, obj))
    return True


class Service:
    """State of one app instance (``app.state.service``)."""

    def __init__(self, settings: Settings, log: logging.Logger):
        self.settings = settings
        self.log = log
        self.metrics = Metrics()
        # Kept here, not in app.metrics: only a process-backed service restarts workers.
        self.worker_restarts = Counter(
            "rodforce_worker_restarts_total",
            "Worker processes that died (killed, out of memory) and were replaced",
            registry=self.metrics.registry)
        self.admission = Waiters(settings.admission_wait_ms / 1e3, settings.admission_waiters)
        self.pool = SolverPool(settings.workers, settings.queue_capacity,
                               on_change=self._pool_changed, log=log,
                               on_restart=lambda seat: self.worker_restarts.inc())
        self.processes: list[dict] = []  # the worker processes' warm-up infos, once ready
        self.waiting_for = "solvers"  # what readiness waits for (None once ready)
        self.ready = threading.Event()
        self.warmup_error: str | None = None
        self.warmup_ms: float | None = None
        self.example: dict | None = None
        self.open_streams = 0  # /v1/stream connections holding a slot (app.stream)
        # Indirection so tests can substitute a slow or failing solver.
        self.estimate_fn: Callable[[Problem], object] = est.estimate
        # The process side (rodforce.app.worker: the entries a worker process runs and what
        # crosses to it), given by the app that starts processes (app.main); it builds on
        # this class, so this module does not import it. None: every solve on threads.
        self.worker = None

    # ------------------------------------------------------------ admission

    def _pool_changed(self, running: int, queued: int) -> None:
        """The pool's counts changed (under its lock, on any thread: so its ``full``,
        which takes the lock, is worked out here from the counts)."""
        self.metrics.pool_changed(running, queued)
        if running + queued < self.pool.workers + self.pool.queue_size:
            self.admission.freed()

    def busy(self, what: str) -> ApiError:
        self.metrics.rejections.labels("queue_full").inc()
        return ApiError(
            503, "overloaded",
            f"{what}: all {self.pool.workers} solver workers are busy and the queue "
            f"({self.pool.queue_size}) is full; retry shortly",
            headers={"Retry-After": str(self.settings.retry_after_s)},
        )

    def stopping(self, what: str) -> ApiError:
        self.metrics.rejections.labels("not_ready").inc()
        return ApiError(503, "shutting_down", f"{what}: the service is shutting down; retry",
                        headers={"Retry-After": str(self.settings.retry_after_s)})

    def require_ready(self) -> None:
        if self.pool.closed:
            raise self.stopping("service")
        if not self.ready.is_set():
            self.metrics.rejections.labels("not_ready").inc()
            why = f" (warm-up failed: {self.warmup_error})" if self.warmup_error else ""
            raise ApiError(503, "not_ready", f"service: solvers are still warming up{why}",
                           headers={"Retry-After": str(self.settings.retry_after_s)})

    async def run(self, what: str, fn, *args, in_process: bool = False):
        """Run ``fn(*args)`` on the pool (in a worker process with ``in_process``):
        ``(result, queue_ms)``; 503 when saturated or when the process died under it."""
        try:
            result, queue_ms = await self.pool.run(fn, *args, in_process=in_process)
        except PoolClosed:  # not "busy": a stopping replica must not look overloaded
            raise self.stopping(what) from None
        except QueueFull:
            raise self.busy(what) from None
        except WorkerLost as exc:
            self.log.error("worker process lost a request", extra={"what": what,
                                                                   "pid": exc.pid})
            raise ApiError(
                503, "worker_lost",
                f"{what}: the solver process handling this request ended before it "
                "answered (killed, or out of memory); a new one is starting. Retry; if "
                "this request fails the same way again, it may be what stops the process "
                "(make it smaller)",
                headers={"Retry-After": str(self.settings.retry_after_s)}) from None
        self.metrics.queue_wait.observe(queue_ms / 1e3)
        return result, queue_ms

    # ------------------------------------------------------------ where a solve runs

    @property
    def in_processes(self) -> bool:
        """Estimates, batches and sequences go to the worker processes: the service has
        them and ``estimate_fn`` is the real solver (a substitute lives here only)."""
        return self.pool.has_processes and self.estimate_fn is est.estimate

    async def run_in_worker(self, what: str, entry, *args):
        """Run a :mod:`rodforce.app.worker` entry in a worker process: ``(value,
        queue_ms)``; its metrics are counted here, the ApiError it raised re-raised."""
        reply, queue_ms = await self.run(what, entry, *args, in_process=True)
        self.count_reply(reply)
        if reply.raised is not None:
            raise self.worker.error_from(reply.raised)
        return reply.value, queue_ms

    async def solve_one(self, body, raw: bool = False) -> tuple[FrameOutcome | None, float]:
        """``/v1/estimate``'s validation, solve and reply on a worker: ``(outcome,
        queue_ms)`` (:meth:`estimate_body`). With ``raw`` the body is the request's bytes,
        parsed there (:meth:`estimate_raw`); the outcome is None when they do not parse."""
        if not self.in_processes:
            return await self.run("estimate", self.estimate_raw if raw else self.estimate_body,
                                  body)
        entry = self.worker.solve_raw if raw else self.worker.solve_body
        value, queue_ms = await self.run_in_worker("estimate", entry, body)
        return (None if value is None else self.worker.outcome_from(value)), queue_ms

    async def solve_batch(self, body: BatchRequest, request_id: str | None):
        """``/v1/estimate/batch``'s validation and solves: ``((items, nodes, solve_ms),
        queue_ms)``, as :meth:`estimate_batch`."""
        if not self.in_processes:
            return await self.run("estimate/batch", self.estimate_batch, body, request_id)
        return await self.run_in_worker("estimate/batch", self.worker.solve_batch, body,
                                        request_id)

    async def solve_sequence(self, body: SequenceRequest, request_id: str | None):
        """``/v1/estimate/sequence``'s reply: ``(reply, queue_ms)``."""
        if not self.in_processes:
            return await self.run("estimate/sequence", run_sequence, self, body, request_id)
        return await self.run_in_worker("estimate/sequence", self.worker.solve_sequence, body,
                                        request_id)

    # ------------------------------------------------------------ metrics

    def note_invalid(self, ctx: dict, err: ApiError) -> None:
        """For a 422: count it, and keep its field names (not values) in the request's
        log context ``ctx``."""
        if err.status != 422:
            return
        self.metrics.rejections.labels("invalid").inc()
        ctx["error_fields"] = [e["field"] for e in err.errors[:10]]

    def count_frame(self, kind: str, outcome: str, n: int = 1) -> None:
        """``rodforce_frames_total{kind, outcome}`` += n (a worker process tallies it)."""
        self.metrics.frames.labels(kind, outcome).inc(n)

    def observe_solve(self, kind: str, method: str, seconds: float) -> None:
        """One solve's time in ``rodforce_solver_duration_seconds``."""
        self.metrics.solver_time.labels(kind, method).observe(seconds)

    def count_reply(self, reply) -> None:
        """Count what a worker process's solves tallied (:class:`app.worker.Reply`)."""
        for kind, outcome, n in reply.frames:
            self.count_frame(kind, outcome, n)
        for kind, method, seconds in reply.solves:
            self.observe_solve(kind, method, seconds)

    # ------------------------------------------------------------ preparing a frame

    def prepare(self, req: EstimateRequest, prefix: str = "") -> tuple[Problem, list[str]]:
        """Check the server limits and build the solver problem (raises ApiError 422).

        Returns the problem and warnings to add to the response.
        """
        s = self.settings
        field = "centerline.slicer_markups" if req.centerline.slicer_markups else \
            "centerline.points"
        n = req.centerline.n_points
        if n > s.max_nodes:
            raise errors.too_large(errors.join_field(prefix, field), n, "points", s.max_nodes,
                                   "MAX_NODES", "resample the centerline more coarsely")
        try:
            problem = req.to_problem()
        except InputError as exc:
            raise errors.from_input_error(exc, prefix) from None
        warnings = list(req.centerline.input_warnings)
        cap = s.max_time_limit_ms
        asked = problem.time_limit_ms
        if asked is not None and asked > cap:
            warnings.append(f"time_limit_ms: capped at {cap:g} ms by the server")
        limit = cap if asked is None else min(asked, cap)
        return dataclasses.replace(problem, time_limit_ms=limit,
                                   max_grid_candidates=s.max_grid_candidates), warnings

    # ------------------------------------------------------------ solving (on a worker)

    def estimate_body(self, body) -> FrameOutcome:
        """``/v1/estimate`` from the request body as read (JSON): validated into an
        :class:`EstimateRequest` (a 422 worded as FastAPI's own validation of the body
        would be), the server's limits checked, solved and the reply written as JSON
        (``content``). Never raises: the outcome carries the error.

        It runs where the solve runs (a worker process): validating 532 points and
        writing the reply are a quarter of what the service's main process would
        otherwise spend on a ``known`` frame, and that process is shared by every worker.
        """
        try:
            req = EstimateRequest.model_validate(body, from_attributes=True)
        except ValidationError as exc:
            return FrameOutcome(error=errors.frame_error(exc, ""))
        try:
            problem, warnings = self.prepare(req)
        except ApiError as exc:
            return FrameOutcome(error=exc, nodes=req.centerline.n_points)
        out = self.solve_frame(problem, warnings)
        out.nodes = req.centerline.n_points
        if out.response is not None:
            out.content, out.response = reply_bytes(out.response), None
        return out

    def estimate_raw(self, raw: bytes) -> FrameOutcome | None:
        """:meth:`estimate_body` of the request's bytes, parsed here as the route parses
        them (:func:`rodforce.app.jsonio.loads`); None when they do not parse, so that the
        route, which words those errors, answers (:mod:`rodforce.app.direct`)."""
        try:
            body = jsonio.loads(raw)
        except Exception:  # JSONDecodeError, UnicodeDecodeError, RecursionError, ValueError
            return None
        return self.estimate_body(body)

    def solve_frame(self, problem: Problem, warnings: list[str], prefix: str = "") -> FrameOutcome:
        """Solve one frame; never raises (the outcome carries the error)."""
        t0 = time.perf_counter()
        out = FrameOutcome()
        try:
            result = self.estimate_fn(problem)
            self._log_fallback(result)
            body = estimate_response(result)
            if not all_finite(body):
                raise ArithmeticError("the solution has non-finite values")
            body["warnings"] = list(body.get("warnings", [])) + warnings
            out.response, out.method = body, str(body["solver"]["method"])
        except Exception as exc:
            out.error = self.error_of(exc, prefix)
        out.solve_ms = (time.perf_counter() - t0) * 1e3
        kind = "ok" if out.error is None else ("failed" if out.error.status >= 500 else "invalid")
        self.count_frame("estimate", kind)
        if out.error is None:
            self.observe_solve("estimate", out.method, out.solve_ms / 1e3)
        return out

    def error_of(self, exc: Exception, prefix: str = "") -> ApiError:
        """The reply for a frame whose solve raised ``exc``: 422 naming the field for bad
        input or a frame that could not be solved, 500 (logged with its traceback) for
        anything else, a bug."""
        if isinstance(exc, InputError):  # bad input found by the solver
            return errors.from_input_error(exc, prefix)
        if isinstance(exc, SOLVE_FAILURES):
            # The numerical problem of this frame could not be solved: the input's fault.
            self.log.warning("solve failed", extra={"error": type(exc).__name__})
            return errors.invalid([{
                "field": errors.join_field(prefix, "solver"),
                "message": f"this frame could not be solved: {exc or type(exc).__name__}",
                "type": "solve_failed",
            }])
        self.log.error("internal error in a solve", exc_info=exc)
        return ApiError(500, "internal_error", "internal error while solving; see the server log")

    def _log_fallback(self, result) -> None:
        """A solver fallback (``rodforce.solver.methods.estimate.solve_with_fallback``) may hide a
        bug in
        the method that failed: log which attempts failed and why, by kind only (the
        reasons are exception texts; no input values are logged)."""
        failed = (getattr(result, "certificate", None) or {}).get("fallback")
        if failed:
            self.log.warning("solver fallback", extra={
                "fallback": [{"method": f.get("method"), "solver": f.get("solver"),
                              "kind": str(f.get("reason", "")).split(":")[0][:60]}
                             for f in failed],
                "answered_by": getattr(result, "method", None)})

    def estimate_batch(self, body: BatchRequest, request_id: str | None = None
                       ) -> tuple[list[dict], int, float]:
        """Validate and solve every frame, in order, on this worker.

        Returns the result items (``app.schemas.BatchItem`` dicts), the total node
        count and the summed solve time (ms). A bad frame gets an error item.
        """
        items: list[dict] = []
        nodes, solve_ms = 0, 0.0
        for i, raw in enumerate(body.frames):
            prefix = f"frames[{i}]"
            item: dict = {"index": i, "id": None, "ok": False}
            if isinstance(raw, dict) and type(raw.get("id")) in (str, int):
                item["id"] = raw["id"]  # echoed even when the frame is invalid
            items.append(item)
            try:
                _, req = body.frame_request(i)
                nodes += req.centerline.n_points
                problem, warnings = self.prepare(req, prefix)
            except (*errors.FRAME_INPUT_ERRORS, ApiError) as exc:
                err = errors.frame_error(exc, prefix)
            else:
                out = self.solve_frame(problem, warnings, prefix)
                solve_ms += out.solve_ms
                if out.error is None:
                    item.update(ok=True, result=out.response)
                else:
                    item["error"] = out.error.body(request_id)
                continue
            self.count_frame("estimate", "invalid")
            item["error"] = err.body(request_id)
        return items, nodes, solve_ms

    # ------------------------------------------------------------ start-up

    def load_example(self) -> None:
        path = self.settings.example_file
        try:
            data = json.loads(path.read_text())
            EstimateRequest.model_validate(data)
        except FileNotFoundError:
            self.log.info("no built-in example", extra={"example_file": str(path)})
            return
        except Exception as exc:  # a broken example must not stop the service
            self.log.error("built-in example is invalid",
                           extra={"example_file": str(path), "error": str(exc)[:300]})
            return
        self.example = data

    def warm_up(self) -> None:
        """Import CVXPY and the solvers and run each path once (off the event loop); with
        worker processes, start them and wait until each has done the same.

        Failing imports (here or in a worker process) keep the service unready; a failing
        warm-up solve is only logged.
        """
        t0 = time.perf_counter()
        started = None
        if self.settings.worker_kind == "processes" and self.worker is None:
            # A Service built without app.main (which gives it the process side): say
            # so rather than fail; every solve then runs on threads.
            self.log.warning("worker processes asked for, but this service has no process "
                             "side (app.main gives it); solving on threads")
        elif self.settings.worker_kind == "processes":
            # The processes warm (in parallel) while this one does.
            spec = self.worker.process_spec(self.settings, self.example)
            started = threading.Thread(target=self._start_processes, args=(spec,),
                                       name="rodforce-workers", daemon=True)
            started.start()
        error = self.warm_solvers()
        if error is not None:
            self.warmup_error = error
            return
        try:
            from rodforce.app import isolate

            isolate.simulate_isolated({"rod": {"length_mm": 50.0}, "n_nodes": 3}, 60.0)
        except Exception as exc:
            self.log.error("simulator check failed: /v1/simulate will fail",
                           extra={"error": f"{type(exc).__name__}: {exc}"})
        if started is not None:
            self.waiting_for = "worker processes"
            started.join()
            if self.warmup_error is not None:
                return
        self.waiting_for = None
        self.warmup_ms = (time.perf_counter() - t0) * 1e3
        self.metrics.ready.set(1)
        self.ready.set()
        self.log.info("ready", extra={"warmup_ms": round(self.warmup_ms, 1),
                                      "methods": sorted(est.METHODS),
                                      "workers": self.pool.workers,
                                      "worker_kind": self.settings.worker_kind,
                                      "processes": [p.get("pid") for p in self.processes],
                                      "queue_size": self.pool.queue_size})

    def _start_processes(self, spec) -> None:
        try:
            self.processes = self.pool.start_processes(spec)
        except WorkerStartFailed as exc:
            self.warmup_error = f"worker process: {exc}"
            self.log.error("a worker process failed to start", extra={"error": str(exc)[:300]})

    def warm_solvers(self) -> str | None:
        """Import the methods and run CVXPY once, then (with an example) one solve per
        method: None, or what failed to import (logged)."""
        try:
            est.warm_up()
        except Exception as exc:
            self.log.exception("warm-up failed")
            return f"{type(exc).__name__}: {exc}"
        if self.example is not None:
            self._warm_methods()
        return None

    def _warm_methods(self) -> None:
        """One solve per available method on the example (errors only logged)."""
        base = EstimateRequest.model_validate(self.example)
        for name in sorted(est.METHODS):
            req = base.model_copy(update={"method": name})
            if name != "known":
                req = req.model_copy(update={"contacts": req.contacts.model_copy(
                    update={"known_positions_mm": None})})
            try:
                limit = min(self.settings.max_time_limit_ms, 2000.0)
                problem = dataclasses.replace(req.to_problem(), time_limit_ms=limit)
                self.estimate_fn(problem)
            except Exception as exc:
                self.log.warning("warm-up solve failed",
                                 extra={"method": name, "error": f"{type(exc).__name__}: {exc}"})
