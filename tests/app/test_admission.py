"""The wait for a solver slot before a 503 (app.admission): first come first served, no
longer than its setting, bounded in number, and through the real service."""

from __future__ import annotations

import asyncio
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from rodforce.app.admission import Waiters
from rodforce.app.settings import Settings
from tests.helpers import running_app


class Slots:
    """A stand-in pool: ``taken`` of ``n`` slots."""

    def __init__(self, n: int, taken: int):
        self.n, self.taken = n, taken

    def full(self) -> bool:
        return self.taken >= self.n


def test_a_free_slot_admits_at_once_and_no_wait_refuses_at_once():
    async def go():
        assert await Waiters(1.0, 4).admit(Slots(1, 0).full)
        t0 = time.perf_counter()
        assert not await Waiters(0.0, 4).admit(Slots(1, 1).full)
        return time.perf_counter() - t0

    assert asyncio.run(go()) < 0.05


def test_the_wait_ends_at_its_limit_without_a_slot():
    async def go():
        t0 = time.perf_counter()
        ok = await Waiters(0.15, 4).admit(Slots(1, 1).full)
        return ok, time.perf_counter() - t0

    ok, took = asyncio.run(go())
    assert not ok and 0.14 <= took < 1.0


def test_a_slot_freed_on_another_thread_admits_the_first_waiter_only():
    """Two waiters, one slot freed by a solver thread: the first to arrive gets it; the
    second waits on to its limit."""
    slots, waiters, order = Slots(1, 1), Waiters(0.6, 4), []

    def free_one():
        time.sleep(0.1)
        slots.taken -= 1  # the job that held it ended ...
        waiters.freed()  # ... and the pool says so, from its thread

    async def waiter(name: str):
        ok = await waiters.admit(slots.full)
        if ok:
            slots.taken += 1  # the admitted request takes the slot
        order.append((name, ok, time.perf_counter()))

    async def go():
        t0 = time.perf_counter()
        first = asyncio.create_task(waiter("first"))
        await asyncio.sleep(0.01)
        second = asyncio.create_task(waiter("second"))
        await asyncio.sleep(0.01)
        threading.Thread(target=free_one).start()
        await asyncio.gather(first, second)
        return t0

    t0 = asyncio.run(go())
    (n1, ok1, t1), (n2, ok2, t2) = order
    assert (n1, ok1, n2, ok2) == ("first", True, "second", False)
    assert 0.09 <= t1 - t0 < 0.4 and t2 - t0 >= 0.55


def test_a_waiter_cancelled_after_its_wake_passes_the_slot_on():
    """A client that goes away just as a slot was freed for it: the next waiter gets it."""
    slots, waiters = Slots(1, 1), Waiters(2.0, 4)

    async def go():
        first = asyncio.create_task(waiters.admit(slots.full))
        await asyncio.sleep(0.01)
        second = asyncio.create_task(waiters.admit(slots.full))
        await asyncio.sleep(0.01)
        slots.taken = 0
        waiters._wake_one()  # the slot freed: the first waiter is woken ...
        first.cancel()  # ... and its request cancelled before it resumes
        t0 = time.perf_counter()
        ok = await second
        return first.cancelled(), ok, time.perf_counter() - t0

    cancelled, ok, took = asyncio.run(go())
    assert cancelled and ok and took < 0.5


def test_no_more_than_the_limit_wait():
    async def go():
        w, slots = Waiters(0.3, 2), Slots(1, 1)
        tasks = [asyncio.create_task(w.admit(slots.full)) for _ in range(2)]
        await asyncio.sleep(0.02)
        assert w.waiting == 2
        t0 = time.perf_counter()
        assert not await w.admit(slots.full)  # the third is refused at once
        took = time.perf_counter() - t0
        await asyncio.gather(*tasks)
        return took

    assert asyncio.run(go()) < 0.05


def test_settings_name_a_negative_wait():
    with pytest.raises(ValueError, match="RODFORCE_ADMISSION_WAIT_MS: must be >= 0"):
        Settings(admission_wait_ms=-1)
    assert Settings.from_env({"RODFORCE_ADMISSION_WAIT_MS": "40"}).admission_wait_ms == 40.0
    assert Settings(workers=2, queue_size=4).admission_waiters == 24


def test_a_request_that_finds_the_service_full_is_served_when_a_slot_frees(known):
    """1 worker, no queue, a 3 s wait: while one slow solve holds the worker, a second
    request waits and is answered 200 after it instead of 503; with the wait off it
    gets its 503 at once."""
    for wait_ms, expected in ((3000.0, [200, 200]), (0.0, [200, 503])):
        with running_app(workers=1, queue_size=0, admission_wait_ms=wait_ms) as c:
            svc = c.app.state.service
            real, started = svc.estimate_fn, threading.Event()

            def slow(problem, real=real, started=started):
                started.set()
                time.sleep(0.4)
                return real(problem)

            svc.estimate_fn = slow
            with ThreadPoolExecutor(2) as ex:
                first = ex.submit(c.post, "/v1/estimate", json=known)
                assert started.wait(10)
                t0 = time.perf_counter()
                second = c.post("/v1/estimate", json=known)
                took = time.perf_counter() - t0
                codes = [first.result().status_code, second.status_code]
            assert codes == expected, (wait_ms, codes, second.text[:200])
            if wait_ms == 0:
                assert took < 0.3 and second.json()["error"] == "overloaded"
