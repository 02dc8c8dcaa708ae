"""The bounded solver pool: N workers, a bounded waiting queue, one admission for all.

Admission is decided up front: ``workers + queue_size`` slots for the whole service; a
submission that finds none free raises :class:`QueueFull` at once (the route answers 503
with ``Retry-After``) instead of queueing without bound. A slot is released only when its
solve has really finished, so a client that disconnects does not free a worker that is
still busy.

A worker is a seat: at most ``workers`` jobs run at once, whatever they are. A job runs
either on a thread of this process (:meth:`SolverPool.submit`: any callable, closures and
stateful objects included: a stream's tracker, a test's substitute solver) or, once
:meth:`SolverPool.start_processes` has given each seat a worker process, in the process
of the seat it gets (``in_process=True``: a module-level function whose arguments and
result pickle, :mod:`rodforce.app.worker`). Threads of one process share one core's worth
of Python (the GIL: two solver threads did 84 ``known`` frames/s where two processes did
272), so the hot paths go to processes and the rest stays on threads, against the same
slots.

Each seat's process is its own :class:`~rodforce.app.pipe_executor.PipeExecutor` (one
process behind a pipe; a third of ``ProcessPoolExecutor``'s cost a job) started by
``spawn`` (``fork`` would copy a process that has threads: the event loop's, uvicorn's,
the warm-up's), so a process that dies breaks only its own executor. The pool dispatches
itself: a job waits in the pool's queue, not in a busy process's, and goes to the first
free seat that can run it; so ``running`` and ``queued`` are exact, and a new process
takes no work before its warm-up function has run in it.

A worker process that dies (killed, out of memory) fails the job it was running with
:class:`WorkerLost` (the job may be what killed it: it is not run again); a job that
finds its process already dead before it starts is queued again at the front. Either way
the seat gets a new process, warmed before it takes work (on failure again after 1, 2,
4 … 30 s). An exception in a solve is delivered to its awaiting request; the worker
survives it (a ``SystemExit`` or other ``BaseException`` on a thread arrives as
:class:`WorkerAborted`, so it cannot stop the event loop).

Admission, dispatch and the processes' lifecycle are one module (over 400 lines) because
they share one lock and one table of seats: split, each part would reach into the other's
state.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, InvalidStateError, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import spawn as _spawn
from pathlib import Path
from typing import Any, TypeVar

from rodforce.app.pipe_executor import PipeExecutor

T = TypeVar("T")

_preparation_data = _spawn.get_preparation_data


def _without_chdir(name: str) -> dict:
    """What a spawned worker is told before it runs, without the working directory by
    its path: the worker already has the parent's (a new process inherits it), and using
    it by its path fails where the path crosses a folder the service's user may not enter
    (a working directory under a private folder): changing to it killed every worker, and
    the same path put in place of ``''`` on ``sys.path`` made .pth files fail on it."""
    data = _preparation_data(name)
    data.pop("dir", None)
    if "" in sys.path and "sys_path" in data:
        i = sys.path.index("")
        if i < len(data["sys_path"]):
            data["sys_path"][i] = ""
    return data


_spawn.get_preparation_data = _without_chdir
RETRY_MAX_S = 30.0  # longest wait between attempts to start a replacement process
STOP_WAIT_S = 5.0  # longest shutdown() waits for the worker processes to end


class QueueFull(Exception):
    """Every worker is busy and the waiting queue is full."""


class PoolClosed(QueueFull):
    """The pool has been shut down (the service is stopping): no new work."""


class WorkerAborted(RuntimeError):
    """A solve ended with a ``BaseException`` that is not an ``Exception`` (``SystemExit``
    from a library, say). Delivered as this instead: asyncio re-raises ``SystemExit`` and
    ``KeyboardInterrupt`` out of the event loop, which would stop the whole server."""


class WorkerLost(RuntimeError):
    """The worker process running the job ended before it answered (killed, or out of
    memory); the seat is getting a new process."""

    def __init__(self, message: str, pid: int | None) -> None:
        super().__init__(message)
        self.pid = pid


class WorkerStartFailed(RuntimeError):
    """A worker process could not be started or warmed."""


@dataclass(frozen=True)
class ProcessSpec:
    """How the pool's worker processes start.

    Attributes
    ----------
    warm : callable
        Module-level function run once in every new process before it takes work, as
        ``warm(*warm_args)``; returns a dict (``pid`` at least), kept as the process's
        info. Raising, or a non-empty ``"error"`` in the dict, fails the start.
    warm_args : tuple
        Its (picklable) arguments.
    initializer, initargs
        Run first in every process, as ``initializer(*initargs)`` (they must unpickle
        without rodforce: :class:`~rodforce.app.pipe_executor.PipeExecutor`).
    context : str
        The multiprocessing start method.
    """

    warm: Callable[..., dict]
    warm_args: tuple = ()
    initializer: Callable[..., object] | None = None
    initargs: tuple = ()
    context: str = "spawn"


class JobFuture(Future):
    """A job's future; ``queue_ms`` is how long it waited for a worker (set once it runs)."""

    queue_ms: float = 0.0


@dataclass(eq=False)
class _Job:
    fn: Callable[..., Any]
    args: tuple
    in_process: bool
    future: JobFuture
    t_submit: float
    started: bool = False  # set_running_or_notify_cancel done (a requeued job has it)


class _Process:
    """One worker process: a single-process executor, warm or not yet."""

    def __init__(self, spec: ProcessSpec) -> None:
        self.executor = PipeExecutor(multiprocessing.get_context(spec.context),
                                     spec.initializer, spec.initargs)
        self.ready = False
        self.info: dict = {}

    @property
    def pid(self) -> int | None:
        return self.info.get("pid")

    def alive(self) -> bool:
        """False once the process has ended, a zombie its executor has not reaped yet
        included (the executor notices a death only a moment later: a job given to it
        meanwhile would be lost with the process, though it never ran)."""
        pid = self.pid
        if pid is None:
            return True
        try:
            stat = Path(f"/proc/{pid}/stat").read_bytes()
        except FileNotFoundError:
            if os.path.isdir("/proc/self"):
                return False
            try:  # no /proc (not Linux): only whether the pid exists
                os.kill(pid, 0)
            except ProcessLookupError:
                return False
            except PermissionError:
                pass
            return True
        except OSError:
            return True
        return stat.rsplit(b")", 1)[-1].split()[:1] != [b"Z"]


@dataclass(eq=False)
class _Seat:
    index: int
    job: _Job | None = None
    proc: _Process | None = None
    failures: int = 0  # consecutive failed starts of its process
    started: Future = field(default_factory=Future)  # first start: warm-up info or error


def _stop_executors(procs: list[_Process]) -> None:
    for proc in procs:
        proc.executor.shutdown(wait=True, cancel_futures=True)


def _settle(fut: Future, result: Any = None, exc: BaseException | None = None) -> None:
    """Complete ``fut`` unless it is already (a start that succeeds as the pool stops)."""
    try:
        if exc is not None:
            fut.set_exception(exc)
        else:
            fut.set_result(result)
    except InvalidStateError:
        pass


class SolverPool:
    """Bounded pool of ``workers`` seats with a queue of ``queue_size``.

    Parameters
    ----------
    workers : int
        Concurrent solves (threads, and worker processes once started).
    queue_size : int
        Solves allowed to wait for a worker.
    on_change : callable, optional
        Called as ``on_change(running, queued)`` whenever either count changes
        (used for the in-flight gauges).
    log : logging.Logger, optional
        Where worker processes that die or fail to start are reported.
    on_restart : callable, optional
        Called with the seat's index each time a dead worker process is replaced.
    """

    def __init__(
        self,
        workers: int,
        queue_size: int,
        on_change: Callable[[int, int], None] | None = None,
        log: logging.Logger | None = None,
        on_restart: Callable[[int], None] | None = None,
    ):
        if workers < 1 or queue_size < 0:
            raise ValueError("workers must be >= 1 and queue_size >= 0")
        self.workers = workers
        self.queue_size = queue_size
        self._threads = ThreadPoolExecutor(workers, thread_name_prefix="rodforce-solver")
        self._seats = [_Seat(i) for i in range(workers)]
        self._pending: deque[_Job] = deque()
        self._lock = threading.Lock()
        self._running = 0
        self._queued = 0
        self._on_change = on_change
        self._on_restart = on_restart
        self._log = log or logging.getLogger("rodforce")
        self._spec: ProcessSpec | None = None
        self._closed = False

    # ------------------------------------------------------------ state

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def full(self) -> bool:
        """Every slot taken (a hint: :meth:`submit` still decides). The counts never
        exceed the slots taken, so a full pool is really full at that instant."""
        with self._lock:
            return self._running + self._queued >= self.workers + self.queue_size

    @property
    def running(self) -> int:
        return self._running

    @property
    def queued(self) -> int:
        return self._queued

    @property
    def has_processes(self) -> bool:
        """Worker processes were started (:meth:`start_processes`)."""
        return self._spec is not None

    def processes(self) -> list[dict]:
        """Per seat: ``pid`` of its worker process (None while none has started),
        ``ready`` (warmed and taking work), ``busy`` (running a job in it)."""
        with self._lock:
            return [{"pid": s.proc.pid if s.proc else None,
                     "ready": bool(s.proc and s.proc.ready),
                     "busy": s.job is not None and s.job.in_process} for s in self._seats]

    def _notify(self) -> None:
        if self._on_change is not None:
            self._on_change(self._running, self._queued)

    # ------------------------------------------------------------ submitting

    def submit(self, fn: Callable[..., T], *args: Any, in_process: bool = False
               ) -> JobFuture:
        """Start ``fn(*args)`` on a worker, or raise :class:`QueueFull` at once.

        ``in_process``: in a worker process (``fn`` and ``args`` must pickle); otherwise
        on a thread of this process. The future carries ``fn``'s return value or
        exception (:class:`WorkerLost` when the process died under it).
        """
        if in_process and self._spec is None:
            raise TypeError("in_process: this pool has no worker processes")
        job = _Job(fn, args, in_process, JobFuture(), time.perf_counter())
        with self._lock:
            if self._closed:
                raise PoolClosed("the pool is shutting down")
            if self._running + self._queued >= self.workers + self.queue_size:
                raise QueueFull(f"{self.workers} workers busy and {self.queue_size} solves "
                                "waiting")
            self._pending.append(job)
            self._queued += 1
            self._notify()
            starts = self._match()
        job.future.add_done_callback(lambda f: f.cancelled() and self._forget(job))
        self._start(starts)
        return job.future

    async def run(self, fn: Callable[..., T], *args: Any, in_process: bool = False
                  ) -> tuple[T, float]:
        """Run ``fn(*args)`` on a worker and await it: ``(result, queue_ms)``.

        Raises
        ------
        QueueFull
            Immediately, when no slot is free.
        """
        fut = self.submit(fn, *args, in_process=in_process)
        result = await asyncio.wrap_future(fut)
        return result, fut.queue_ms

    def _forget(self, job: _Job) -> None:
        """A job cancelled while it waited (its request was cancelled): free its slot."""
        with self._lock:
            if job in self._pending:
                self._pending.remove(job)
                self._queued -= 1
                self._notify()

    # ------------------------------------------------------------ dispatching

    def _match(self) -> list[tuple[_Seat, _Job]]:
        """Give waiting jobs, in order, the free seats that can run them (under the
        lock): a process job a seat with a warm process; a thread job any free seat,
        preferably one whose process cannot take work anyway."""
        starts: list[tuple[_Seat, _Job]] = []
        free = [s for s in self._seats if s.job is None]
        i, changed = 0, False
        while free and i < len(self._pending):
            job = self._pending[i]
            if job.in_process:
                seat = next((s for s in free if s.proc is not None and s.proc.ready), None)
            else:
                seat = next((s for s in free if s.proc is None or not s.proc.ready), free[0])
            if seat is None:
                i += 1
                continue
            del self._pending[i]
            self._queued -= 1
            changed = True
            if not job.started:
                if not job.future.set_running_or_notify_cancel():
                    continue  # cancelled while it waited
                job.started = True
            free.remove(seat)
            seat.job = job
            self._running += 1
            starts.append((seat, job))
        if changed:
            self._notify()
        return starts

    def _start(self, starts: list[tuple[_Seat, _Job]]) -> None:
        for seat, job in starts:
            job.future.queue_ms = (time.perf_counter() - job.t_submit) * 1e3
            if not job.in_process:
                try:
                    self._threads.submit(self._run_here, seat, job)
                except RuntimeError:  # shut down between the match and here
                    self._complete(seat, job, exc=PoolClosed("the pool is shutting down"))
                continue
            proc = seat.proc
            try:
                if not proc.alive():
                    raise BrokenProcessPool("the worker process has ended")
                inner = proc.executor.submit(job.fn, *job.args)
            except (BrokenProcessPool, RuntimeError):
                if self._closed:
                    self._complete(seat, job, exc=PoolClosed("the pool is shutting down"))
                    continue
                # The process died while idle: the job never reached it. Back to the
                # front of the queue (its slot stays taken), and the seat gets a new one.
                with self._lock:
                    seat.job = None
                    self._running -= 1
                    self._pending.appendleft(job)
                    self._queued += 1
                    self._notify()
                self._replace(seat, proc, "found dead before a job")
                with self._lock:
                    more = self._match()
                self._start(more)
                continue
            inner.add_done_callback(lambda f, s=seat, j=job, p=proc: self._ended(s, j, p, f))

    def _run_here(self, seat: _Seat, job: _Job) -> None:
        """A thread job, on a pool thread: its outcome goes to its future."""
        try:
            result = job.fn(*job.args)
        except Exception as exc:
            self._complete(seat, job, exc=exc)
        except BaseException as exc:
            aborted = WorkerAborted(f"the solve ended with {type(exc).__name__}")
            aborted.__cause__ = exc
            self._complete(seat, job, exc=aborted)
        else:
            self._complete(seat, job, result=result)

    def _ended(self, seat: _Seat, job: _Job, proc: _Process, inner: Future) -> None:
        """A process job's executor future is done (in the executor's thread)."""
        if inner.cancelled():  # the executor was shut down under it
            self._complete(seat, job, exc=PoolClosed("the pool is shutting down"))
            return
        exc = inner.exception()
        if isinstance(exc, BrokenProcessPool):
            pid = proc.pid
            self._replace(seat, proc, "died while running a job")
            exc = PoolClosed("the pool is shutting down") if self._closed else WorkerLost(
                f"the worker process (pid {pid}) ended before it answered (killed, or out "
                "of memory)", pid)
            self._complete(seat, job, exc=exc)
            return
        if exc is not None:
            self._complete(seat, job, exc=exc)
        else:
            self._complete(seat, job, result=inner.result())

    def _complete(self, seat: _Seat, job: _Job, result: Any = None,
                  exc: BaseException | None = None) -> None:
        """Free the seat first (whoever sees the result also sees the free slot), then
        deliver the outcome, then start what was waiting for the seat."""
        with self._lock:
            seat.job = None
            self._running -= 1
            self._notify()
            starts = [] if self._closed else self._match()
        if exc is not None:
            job.future.set_exception(exc)
        else:
            job.future.set_result(result)
        self._start(starts)

    # ------------------------------------------------------------ worker processes

    def start_processes(self, spec: ProcessSpec) -> list[dict]:
        """Give every seat a worker process, warm each (in parallel) and return their
        warm-up infos, once all are ready (blocks: call it off the event loop).

        Raises
        ------
        WorkerStartFailed
            A process could not be started or its warm-up failed (it is not retried).
        """
        if self._spec is not None:
            raise RuntimeError("worker processes already started")
        self._spec = spec
        for seat in self._seats:
            self._launch(seat, retry=False)
        return [seat.started.result() for seat in self._seats]

    def _launch(self, seat: _Seat, retry: bool) -> None:
        """Start a new process for ``seat`` and warm it; it takes work once warm."""
        if self._closed:
            return
        try:
            proc = _Process(self._spec)
            with self._lock:
                if self._closed:
                    proc.executor.shutdown(wait=False)
                    return
                seat.proc = proc
            warm = proc.executor.submit(self._spec.warm, *self._spec.warm_args)
        except (OSError, RuntimeError, BrokenProcessPool) as exc:  # no process left, say
            self._start_failed(seat, f"{type(exc).__name__}: {exc}", retry)
            return
        warm.add_done_callback(lambda f: self._warmed(seat, proc, f, retry))

    def _warmed(self, seat: _Seat, proc: _Process, warm: Future, retry: bool) -> None:
        exc = None if warm.cancelled() else warm.exception()
        info = warm.result() if exc is None and not warm.cancelled() else {}
        error = (f"{type(exc).__name__}: {exc}" if exc is not None else
                 "cancelled" if warm.cancelled() else info.get("error"))
        if error:
            proc.executor.shutdown(wait=False, cancel_futures=True)
            self._start_failed(seat, error, retry)
            return
        with self._lock:
            proc.info, proc.ready, seat.failures = dict(info), True, 0
            starts = [] if self._closed else self._match()
        _settle(seat.started, result=dict(info))
        if retry:
            self._log.info("worker process replaced", extra={"seat": seat.index,
                                                             "pid": proc.pid})
        self._start(starts)

    def _start_failed(self, seat: _Seat, error: str, retry: bool) -> None:
        if self._closed:
            return
        seat.failures += 1
        if not retry:  # at start-up: the service stays unready and says why
            _settle(seat.started, exc=WorkerStartFailed(error))
            return
        delay = min(2.0 ** (seat.failures - 1), RETRY_MAX_S)
        self._log.error("worker process failed to start; trying again",
                        extra={"seat": seat.index, "error": error[:300],
                               "retry_in_s": delay})
        timer = threading.Timer(delay, self._launch, (seat, True))
        timer.daemon = True
        timer.start()

    def _replace(self, seat: _Seat, proc: _Process, why: str) -> None:
        """``proc`` (the process of ``seat``) is dead: start its successor, once."""
        with self._lock:
            if seat.proc is not proc or self._closed:
                return  # already replaced, or stopping
            proc.ready = False
        proc.executor.shutdown(wait=False, cancel_futures=True)
        self._log.error("worker process ended; starting a new one",
                        extra={"seat": seat.index, "pid": proc.pid, "why": why})
        if self._on_restart is not None:
            self._on_restart(seat.index)
        self._launch(seat, retry=True)

    # ------------------------------------------------------------ stopping

    def shutdown(self) -> None:
        """Stop accepting work; drop queued solves, let running ones on threads finish in
        the background, and stop the worker processes (one still running a solve is
        terminated: the server is stopping and nobody waits for its answer)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            dropped = list(self._pending)
            self._pending.clear()
            self._queued = 0
            self._notify()
            procs = [s.proc for s in self._seats if s.proc is not None]
            busy = [s.proc.pid for s in self._seats
                    if s.proc is not None and s.job is not None and s.job.in_process]
        for seat in self._seats:  # a start still warming: nobody waits for it now
            _settle(seat.started, exc=WorkerStartFailed("the pool is shutting down"))
        for job in dropped:
            if job.started:  # requeued after its process died: no longer cancellable
                job.future.set_exception(PoolClosed("the pool is shutting down"))
            else:
                job.future.cancel()
        self._threads.shutdown(wait=False, cancel_futures=True)
        for pid in busy:
            # Only busy ones: their process is alive (it has not answered), so the pid is
            # still theirs. An idle process exits on the executor's shutdown by itself.
            if pid is not None:
                try:
                    os.kill(pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        # Wait (a little) for the processes to end: uvicorn ends a server stopped by a
        # signal by raising it again, which skips the exit handlers that would otherwise
        # stop them. A process still warming up may outlast it (it ends with the service,
        # app.worker's watch on its parent).
        if procs:
            stopper = threading.Thread(target=_stop_executors, args=(procs,), daemon=True,
                                       name="rodforce-pool-stop")
            stopper.start()
            stopper.join(STOP_WAIT_S)
            for seat in self._seats:
                seat.proc = None
