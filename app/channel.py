"""One worker process on one pipe: what a solver seat of :mod:`rodforce.app.pool` runs on.

A job is pickled and written to the process's end of a duplex pipe by the thread that
submits it (the event loop, for a request): no thread of this process stands between the
request and the worker. ``concurrent.futures.ProcessPoolExecutor`` put two there (its
manager thread, woken through a pipe of its own, and its call queue's feeder thread, each
taking the GIL in turn). Behind a request that costs two wake-ups and two GIL hand-overs,
which on a 2-core machine with the other core solving was about 2 ms of a ``known`` frame's
HTTP overhead (the median of ``ProcessPoolExecutor.submit`` in the server).

Replies come back on the same pipe in the order of the jobs, and one reader thread per
process waits on the pipe and the process's sentinel together: a reply completes the
oldest job's future; the process ending (killed, out of memory) fails every job not yet
answered with :class:`~concurrent.futures.process.BrokenProcessPool`, and so does any
later :meth:`ProcessChannel.submit`: the interface of ``ProcessPoolExecutor(max_workers=1)``
that the pool relies on.

In the process, :func:`_serve` runs the initializer, then each job as it arrives; an
exception a job raises (``BaseException`` included) is sent back as the job's exception,
with its traceback as its ``__cause__`` (as the executor does), and a value or exception
that does not pickle is sent as a ``RuntimeError`` saying so.
"""

from __future__ import annotations

import multiprocessing
import threading
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.connection import wait
from multiprocessing.reduction import ForkingPickler
from typing import Any

_STOP = b""  # an empty message: the process exits once it has answered the jobs before it


class RemoteTraceback(Exception):
    """The traceback of an exception raised in the worker process (its ``__cause__``)."""

    def __str__(self) -> str:
        return self.args[0]


def _rebuild(exc: BaseException, tb: str) -> BaseException:
    exc.__cause__ = RemoteTraceback(tb)
    return exc


class _Raised:
    """An exception on its way back, with its traceback as text (tracebacks do not
    pickle)."""

    def __init__(self, exc: BaseException) -> None:
        self.exc = exc
        self.tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))

    def __reduce__(self):
        return _rebuild, (self.exc, self.tb)


def _serve(conn, initializer: Callable[..., object] | None, initargs: tuple) -> None:
    """The worker process: the initializer, then job after job until the pipe closes or
    :data:`_STOP` arrives."""
    if initializer is not None:
        initializer(*initargs)
    while True:
        try:
            msg = conn.recv_bytes()
        except (EOFError, OSError, KeyboardInterrupt):
            return
        if msg == _STOP:
            return
        try:
            fn, args = ForkingPickler.loads(msg)
            reply = (True, fn(*args))
        except BaseException as exc:  # everything goes back to the job's future
            reply = (False, _Raised(exc))
        try:
            out = ForkingPickler.dumps(reply)
        except Exception as exc:
            what = "result" if reply[0] else "exception"
            out = ForkingPickler.dumps((False, _Raised(RuntimeError(
                f"the job's {what} could not be sent back from the worker process: "
                f"{type(exc).__name__}: {exc}"))))
        try:
            conn.send_bytes(out)
        except (OSError, KeyboardInterrupt):
            return


class ProcessChannel:
    """A worker process started by ``context``, running ``initializer(*initargs)`` first,
    then the jobs :meth:`submit` sends it, one at a time in order.

    Parameters
    ----------
    context : multiprocessing context
        How the process starts (``spawn`` for the service).
    initializer, initargs
        Run first in the process.
    """

    def __init__(self, context=None, initializer: Callable[..., object] | None = None,
                 initargs: tuple = ()) -> None:
        ctx = context or multiprocessing.get_context()
        self._conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_serve, args=(child, initializer, initargs),
                                   daemon=True, name="rodforce-worker")
        self.process.start()
        child.close()
        self._lock = threading.Lock()
        self._waiting: deque[Future] = deque()
        self._broken = False
        self._stopping = False
        self._reader = threading.Thread(target=self._read, daemon=True,
                                        name="rodforce-worker-reader")
        self._reader.start()

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Send ``fn(*args)`` to the process; its future carries the value or exception.

        Raises
        ------
        BrokenProcessPool
            The process has ended.
        RuntimeError
            After :meth:`shutdown`.
        """
        fut: Future = Future()
        try:
            msg = ForkingPickler.dumps((fn, args))
        except Exception as exc:  # as the executor: a job that does not pickle fails itself
            fut.set_exception(exc)
            return fut
        with self._lock:
            if self._broken:
                raise BrokenProcessPool("the worker process has ended")
            if self._stopping:
                raise RuntimeError("cannot submit after shutdown")
            self._waiting.append(fut)
            try:
                self._conn.send_bytes(msg)
            except OSError as exc:
                self._waiting.pop()
                raise BrokenProcessPool(f"the worker process has ended ({exc})") from None
        fut.set_running_or_notify_cancel()
        return fut

    def _read(self) -> None:
        conn, sentinel = self._conn, self.process.sentinel
        while True:
            try:
                ready = wait([conn, sentinel])
                if conn not in ready:  # ended, and nothing more to read
                    break
                msg = conn.recv_bytes()
            except (EOFError, OSError):
                break
            try:
                ok, value = ForkingPickler.loads(msg)
            except Exception as exc:  # an exception type whose constructor unpickling fails
                ok, value = False, RuntimeError(
                    "the worker process's reply could not be read here: "
                    f"{type(exc).__name__}: {exc}")
            with self._lock:
                fut = self._waiting.popleft() if self._waiting else None
            if fut is None:
                continue
            if ok:
                fut.set_result(value)
            else:
                fut.set_exception(value)
        with self._lock:
            self._broken = True
            left = list(self._waiting)
            self._waiting.clear()
        for fut in left:
            fut.set_exception(BrokenProcessPool(
                "the worker process ended before it answered"))
        self.process.join(timeout=1.0)
        conn.close()

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        """No more jobs; the process exits once it has answered those it has (with
        ``wait``, this returns once it has). ``cancel_futures`` is accepted for the
        executor's interface: a job here is already in the process, never waiting."""
        with self._lock:
            first = not self._stopping
            self._stopping = True
            if first and not self._broken:
                try:
                    self._conn.send_bytes(_STOP)
                except OSError:
                    pass
        if wait:
            self._reader.join()
