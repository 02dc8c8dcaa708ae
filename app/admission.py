"""A short wait for a solver slot before a 503: clients that retry at once cost little.

A solve request that finds every slot taken (``workers + queue``) is not turned away at
once: it waits, first come first served, up to ``RODFORCE_ADMISSION_WAIT_MS`` for a slot
to free, and goes on to the app when one does. Only when none frees in that time does it
get its 503 (``overloaded``, with ``Retry-After``).

Why: a client that resends every 503 at once (no backoff) otherwise makes as many
requests as the cores can refuse - hundreds to a thousand 503s a second, each costing the
main process 0.4-0.75 ms of CPU that the solvers need (``benchmarks/load.py
--retry-storm``). Waiting holds no slot and no CPU (an awaited future), so a retrying
client makes at most one request per wait, and a request that would have won a slot a few
milliseconds later is served instead of refused.

At most :attr:`Waiters.limit` requests wait (each holds its body, at most
``RODFORCE_MAX_BODY_MB``); a request beyond them, or any request while the wait is 0,
gets its 503 at once, as without the wait.

Slots are not reserved: a waiter woken by a freed slot goes on to the app, whose
submission decides (it may still find the pool full and answer 503).
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Callable


class Waiters:
    """Requests waiting for a solver slot, woken one at a time as slots free.

    Parameters
    ----------
    wait_s : float
        Longest wait for a slot (s); 0 turns the wait off.
    limit : int
        Requests allowed to wait at once.
    """

    def __init__(self, wait_s: float, limit: int):
        self.wait_s = wait_s
        self.limit = limit
        self._queue: deque[asyncio.Future] = deque()
        self._loop: asyncio.AbstractEventLoop | None = None

    @property
    def waiting(self) -> int:
        return sum(not f.done() for f in self._queue)

    def freed(self) -> None:
        """A slot was freed (called from any thread: a solver thread, a pool callback)."""
        loop = self._loop
        if loop is not None and self._queue:
            try:
                loop.call_soon_threadsafe(self._wake_one)
            except RuntimeError:  # the loop has closed: nobody is waiting any more
                pass

    def wake_if_free(self, full: Callable[[], bool]) -> None:
        """Wake a waiter when a slot is free (on the event loop): after a request that was
        let in left its slot unused (refused as invalid, say), nothing else would."""
        if self._queue and not full():
            self._wake_one()

    def _wake_one(self) -> None:
        while self._queue:
            f = self._queue.popleft()
            if not f.done():
                f.set_result(None)
                return

    async def admit(self, full: Callable[[], bool]) -> bool:
        """Wait (up to :attr:`wait_s`, in arrival order) until ``full()`` is False.

        Returns
        -------
        bool
            True when a slot is free, False when the wait ran out, or no wait is allowed
            (``wait_s`` 0, or :attr:`limit` requests already waiting).
        """
        if not full():
            return True
        if self.wait_s <= 0 or self.waiting >= self.limit:
            return False
        loop = asyncio.get_running_loop()
        self._loop = loop
        deadline = loop.time() + self.wait_s
        first = True
        while full():
            remaining = deadline - loop.time()
            if remaining <= 0:
                return False
            f = loop.create_future()
            # Woken, but another request took the slot: first in line for the next one.
            (self._queue.append if first else self._queue.appendleft)(f)
            first = False
            try:
                async with asyncio.timeout(remaining):
                    await f
            except TimeoutError:
                if f.done() and not f.cancelled():
                    self._wake_one()  # woken as the time ran out: pass the slot on
                return not full()
            except asyncio.CancelledError:  # the client went away while it waited
                if f.done() and not f.cancelled():
                    self._wake_one()  # woken first: pass the slot on
                raise
        return True
