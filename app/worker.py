"""Both sides of a solver worker process: what runs in it, and what crosses to it.

With ``RODFORCE_WORKER_KIND=processes`` (``rodforce serve``'s default) each solver worker
is a process (:class:`rodforce.app.pool.SolverPool`). ``/v1/estimate``,
``/v1/estimate/batch`` and ``/v1/estimate/sequence`` send their solver work here: the
entries :func:`solve_raw`, :func:`solve_body`, :func:`solve_batch` and
:func:`solve_sequence` run the service's own code (:class:`rodforce.app.service.Service`,
built once per process from the main process's settings) and return a :class:`Reply` of
plain data; a single frame's body is parsed (the bytes as read, :mod:`rodforce.app.direct`)
and validated here, and its reply written as JSON here. Everything else stays in the main
process: HTTP, reading the other routes' JSON, admission, metrics, the logs of requests,
readiness.

What crosses the boundary must pickle:

- an :class:`~rodforce.app.errors.ApiError` does not (its constructor takes more than its
  message), so it travels as :func:`error_state` and is rebuilt by :func:`error_from`;
- the metrics a solve counts are tallied here (:class:`WorkerService`) and counted in the
  main process (``Service.count_reply``), whose ``/metrics`` is the service's;
- log lines are written here, as the same JSON lines on the same stderr (with
  ``worker_pid``).

A process starts with :data:`BOOT` (the site directories of the main process, so that an
interpreter given a virtual environment's ``site-packages`` imports rodforce here too;
one BLAS thread; JSON logging; a watch on the parent) and is warmed by :func:`warm_up`
(imports, one solve per method on the example) before it takes work.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    # One BLAS thread per solve (as in app.main): the processes are the parallelism.
    os.environ.setdefault(_var, "1")

import dataclasses  # noqa: E402
import logging  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from typing import Any  # noqa: E402

from rodforce.app.errors import ApiError  # noqa: E402
from rodforce.app.isolate import _site_dirs  # noqa: E402  (what the simulator's child gets)
from rodforce.app.pool import ProcessSpec  # noqa: E402
from rodforce.app.schemas import BatchRequest  # noqa: E402
from rodforce.app.service import FrameOutcome, Service  # noqa: E402
from rodforce.app.settings import Settings  # noqa: E402

BOOT = ("import os\n"
        "for v in ('OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS', 'OMP_NUM_THREADS'):\n"
        "    os.environ.setdefault(v, '1')\n"
        "import site\n"
        "for d in {sites!r}:\n"
        "    site.addsitedir(d)\n"
        "from rodforce.app.worker import init_process\n"
        "init_process({level!r})\n")
"""The initializer of every worker process (run by ``exec``: a builtin, so that it
unpickles before rodforce can be imported there, which the site directories it adds may
be needed for; app.isolate starts the simulator's child the same way)."""

PARENT_CHECK_S = 1.0


# -- what crosses --------------------------------------------------------------------------
def error_state(err: ApiError) -> dict:
    """An :class:`ApiError` as plain data (it does not pickle itself)."""
    return {"status": err.status, "error": err.error, "message": err.message,
            "errors": list(err.errors), "headers": dict(err.headers)}


def error_from(state: dict) -> ApiError:
    """The :class:`ApiError` of :func:`error_state`."""
    return ApiError(state["status"], state["error"], state["message"], state["errors"],
                    headers=state["headers"])


@dataclass
class Reply:
    """What an entry sends back: its value, or the ApiError it raised (as
    :func:`error_state`), and the metrics its solves count in the main process:
    ``frames`` ``(kind, outcome, n)`` for ``rodforce_frames_total``, ``solves`` ``(kind,
    method, seconds)`` for ``rodforce_solver_duration_seconds``."""

    value: Any = None
    raised: dict | None = None
    frames: list[tuple[str, str, int]] = field(default_factory=list)
    solves: list[tuple[str, str, float]] = field(default_factory=list)


def outcome_from(value: tuple) -> FrameOutcome:
    """The :class:`FrameOutcome` of :func:`solve_body`'s value."""
    response, error, solve_ms, method, content, nodes = value
    return FrameOutcome(response, None if error is None else error_from(error), solve_ms,
                        method, content, nodes)


def process_spec(settings: Settings, example: dict | None) -> ProcessSpec:
    """How the pool starts this service's worker processes."""
    # Absolute ones only: a relative entry (one a .pth file added) would be read against
    # the working directory, which the service's user may not be able to list.
    sites = [d for d in _site_dirs() if os.path.isabs(d)]
    boot = BOOT.format(sites=sites, level=settings.log_level)
    # exec(boot, {}): in a namespace of its own, not the executor module's globals.
    return ProcessSpec(warm=warm_up, warm_args=(settings, example), initializer=exec,
                       initargs=(boot, {}), context="spawn")


# -- in the worker process -----------------------------------------------------------------
class WorkerService(Service):
    """The service's solve code in a worker process. Metrics are tallied for the reply
    instead of counted here: the main process counts them."""

    def __init__(self, settings: Settings, log: logging.Logger) -> None:
        # Threads, one: this Service never submits to a pool of its own.
        super().__init__(dataclasses.replace(settings, worker_kind="threads", workers=1),
                         log)
        self.reply = Reply()

    def count_frame(self, kind: str, outcome: str, n: int = 1) -> None:
        self.reply.frames.append((kind, outcome, n))

    def observe_solve(self, kind: str, method: str, seconds: float) -> None:
        self.reply.solves.append((kind, method, seconds))


_svc: WorkerService | None = None


class _Pid(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        record.worker_pid = os.getpid()
        return True


def init_process(log_level: str) -> None:
    """First thing in a worker process: JSON logs on the inherited stderr (Python
    warnings too), and a thread that ends the process if the service's process dies (a
    killed server would otherwise leave it waiting for work forever)."""
    import logging.config

    from rodforce.app.jsonlog import logging_config

    logging.config.dictConfig(logging_config(log_level))
    logging.captureWarnings(True)
    for handler in logging.getLogger("rodforce").handlers:
        handler.addFilter(_Pid())
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(PARENT_CHECK_S)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=watch, name="rodforce-parent-watch", daemon=True).start()


def warm_up(settings: Settings, example: dict | None) -> dict:
    """Build this process's service and warm its solvers (imports, one solve per method
    on ``example``): ``{"pid", "warmup_ms", "error"}``, ``error`` None when it worked."""
    global _svc
    from rodforce.app.jsonlog import get_logger

    t0 = time.perf_counter()
    _svc = WorkerService(settings, get_logger())
    _svc.example = example
    error = _svc.warm_solvers()
    return {"pid": os.getpid(), "warmup_ms": round((time.perf_counter() - t0) * 1e3, 1),
            "error": error}


def _call(fn, *args) -> Reply:
    """Run an entry's work with a fresh tally; an ApiError it raises is sent as data, any
    other exception is logged here (with its traceback) and sent as a 500."""
    svc = _svc
    if svc is None:  # only if the pool gave work to an unwarmed process: a bug
        raise RuntimeError("worker process used before its warm-up")
    svc.reply = reply = Reply()
    try:
        reply.value = fn(svc, *args)
    except ApiError as exc:
        reply.raised = error_state(exc)
    except Exception as exc:
        svc.log.error("internal error in a worker process", exc_info=exc)
        reply.raised = error_state(ApiError(500, "internal_error",
                                            "internal error while solving; see the server log"))
    return reply


def outcome_state(out: FrameOutcome) -> tuple:
    """What crosses back for a frame's outcome (:func:`outcome_from` reads it)."""
    return (out.response, None if out.error is None else error_state(out.error),
            out.solve_ms, out.method, out.content, out.nodes)


def solve_body(body) -> Reply:
    """``Service.estimate_body`` here (``/v1/estimate``: the body as read, validated
    here); the value is ``(response, error state, solve_ms, method, content, nodes)``
    (:func:`outcome_from` makes it the :class:`FrameOutcome`)."""
    return _call(lambda svc, b: outcome_state(svc.estimate_body(b)), body)


def solve_raw(raw: bytes) -> Reply:
    """``Service.estimate_raw`` here (``/v1/estimate``'s bytes, parsed here,
    :mod:`rodforce.app.direct`); the value is as :func:`solve_body`'s, or None when the
    bytes do not parse."""
    def entry(svc: WorkerService, b: bytes) -> tuple | None:
        out = svc.estimate_raw(b)
        return None if out is None else outcome_state(out)

    return _call(entry, raw)


def solve_batch(body: BatchRequest, request_id: str | None) -> Reply:
    """``Service.estimate_batch`` here (validating each frame too): ``(items, nodes,
    solve_ms)``."""
    return _call(lambda svc, b, rid: svc.estimate_batch(b, rid), body, request_id)


def solve_sequence(body, request_id: str | None) -> Reply:
    """``run_sequence`` (``/v1/estimate/sequence``) here: the reply dict."""
    from rodforce.app.sequences import run_sequence

    return _call(run_sequence, body, request_id)
