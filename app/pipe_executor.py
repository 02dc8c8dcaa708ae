"""One worker process behind a pipe: what :mod:`rodforce.app.pool` gives each seat.

``ProcessPoolExecutor(max_workers=1)`` hands a job over through a queue and two threads of
this process (a feeder that writes it, a manager that reads the result): each wakes once
a job, and a 12 kB job cost 0.46-0.53 ms of round trip and 0.41-0.46 ms of this process's
CPU. Here a job is written to the pipe by whoever submits it and its result is read by
one thread: 0.18-0.20 ms and 0.17 ms (a micro-benchmark on the development machine, the
same bodies). A seat runs one job at a time, so nothing queues here.

The interface is the subset of ``concurrent.futures.Executor`` the pool uses: ``submit``
returns a :class:`~concurrent.futures.Future`; a process that ends (killed, out of memory)
fails the jobs it had with :class:`~concurrent.futures.process.BrokenProcessPool`, as the
standard executor does, and so does every later ``submit``; ``shutdown`` ends the process.

The child starts on ``exec`` of :data:`SERVE` (a builtin, as ``ProcessPoolExecutor``'s
target is the standard library's): its arguments unpickle before rodforce can be imported
there, which the ``initializer`` (:data:`rodforce.app.worker.BOOT`: the site directories)
may be needed for.
"""

from __future__ import annotations

import multiprocessing
import pickle
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures.process import BrokenProcessPool
from typing import Any

SERVE = ("if initializer is not None:\n"
         "    initializer(*initargs)\n"
         "from rodforce.app.pipe_executor import serve\n"
         "serve(conn)\n")
"""What the child runs (``exec(SERVE, {"conn", "initializer", "initargs"})``)."""

INLINE_BYTES = 1 << 20
"""Jobs up to this size are written by the submitting thread (the event loop's: a pipe
takes 64 kB at once and the idle child drains the rest at memory speed); larger ones (a
batch, a sequence) by a thread of their own, so the loop never waits on the child."""

STOP = b""
"""The message that ends the child's loop."""


def serve(conn) -> None:
    """The child's loop: run each ``(fn, args)`` it is sent and send back ``(True,
    result)`` or ``(False, exception)``, until :data:`STOP` or the pipe closes. A
    ``KeyboardInterrupt`` (Ctrl-C at a terminal reaches the whole process group) ends it
    quietly: the service's process stops its workers itself."""
    try:
        _serve(conn)
    except KeyboardInterrupt:
        pass


def _serve(conn) -> None:
    while True:
        try:
            data = conn.recv_bytes()
        except (EOFError, OSError):
            return
        if data == STOP:
            return
        try:
            fn, args = pickle.loads(data)
            out = (True, fn(*args))
        except Exception as exc:
            out = (False, exc)
        try:
            reply = pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # a result or an exception that does not pickle
            reply = pickle.dumps((False, RuntimeError(
                f"the worker's {'result' if out[0] else 'exception'} cannot be sent back: "
                f"{type(exc).__name__}: {exc}; it was {out[1]!r:.300}")))
        try:
            conn.send_bytes(reply)
        except OSError:  # the parent has gone
            return


class PipeExecutor:
    """One process started by ``context`` that runs the jobs it is sent, one at a time.

    Parameters
    ----------
    context : multiprocessing context
        How the process starts (the pool uses ``spawn``).
    initializer, initargs
        Run first in the process, as ``initializer(*initargs)``; they must pickle
        without rodforce (a builtin such as ``exec``).
    """

    def __init__(self, context: multiprocessing.context.BaseContext,
                 initializer: Callable[..., object] | None = None, initargs: tuple = ()):
        ours, theirs = context.Pipe(duplex=True)
        self._proc = context.Process(
            target=exec, daemon=True, name="rodforce-worker",
            args=(SERVE, {"conn": theirs, "initializer": initializer, "initargs": initargs}))
        self._proc.start()
        theirs.close()  # only the child's copy stays open: its end closes when it dies
        self._conn = ours
        self._lock = threading.Lock()
        self._jobs: deque[Future] = deque()
        self._broken = False
        self._closed = False
        self._reader = threading.Thread(target=self._read, daemon=True,
                                        name="rodforce-worker-reader")
        self._reader.start()

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Run ``fn(*args)`` in the process (both must pickle): its future."""
        data = pickle.dumps((fn, args), protocol=pickle.HIGHEST_PROTOCOL)
        fut: Future = Future()
        with self._lock:
            if self._closed:
                raise RuntimeError("cannot schedule new futures after shutdown")
            if self._broken:
                raise BrokenProcessPool("the worker process has ended")
            fut.set_running_or_notify_cancel()
            self._jobs.append(fut)
            if len(data) <= INLINE_BYTES:
                self._send(data)
            else:
                threading.Thread(target=self._send, args=(data,), daemon=True,
                                 name="rodforce-worker-send").start()
        return fut

    def _send(self, data: bytes) -> None:
        try:
            self._conn.send_bytes(data)
        except OSError:  # the process has ended: the reader fails the job
            pass

    def _read(self) -> None:
        """Deliver each result to the oldest job; when the process ends, fail the rest."""
        while True:
            try:
                data = self._conn.recv_bytes()
            except (EOFError, OSError):
                break
            try:
                ok, value = pickle.loads(data)
            except Exception as exc:  # an exception class whose arguments do not rebuild it
                ok, value = False, RuntimeError(
                    f"the worker's reply cannot be read: {type(exc).__name__}: {exc}")
            with self._lock:
                fut = self._jobs.popleft()
            if ok:
                fut.set_result(value)
            else:
                fut.set_exception(value)
        with self._lock:
            self._broken = True
            left = list(self._jobs)
            self._jobs.clear()
        for fut in left:
            fut.set_exception(BrokenProcessPool(
                "the worker process ended before it answered"))

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        """Stop the process: it ends after the job it is running (``cancel_futures``: no
        job waits here to be cancelled; accepted for the executor's signature). With
        ``wait``, until it has ended."""
        with self._lock:
            if not self._closed:
                self._closed = True
                if not self._broken:
                    self._send(STOP)
        if wait:
            self._proc.join()
            self._reader.join()
            self._conn.close()
