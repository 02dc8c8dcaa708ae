"""How much parallel work the machine allows right now (shared by the benchmarks that
compare 1 and 2 processes: ``load.py``, ``reanalyze.py``).

On a shared machine other jobs take cores from minute to minute, so a 2-process speed-up
is only meaningful beside what 2 busy processes could do at the same moment.
"""

from __future__ import annotations

import os
import time


def _burn(n: int) -> float:
    """Wall seconds of a pure-Python loop of ``n`` steps."""
    t0 = time.perf_counter()
    s = 0
    for i in range(n):
        s += i * i
    return time.perf_counter() - t0


def _pid_after(sleep_s: float) -> int:
    time.sleep(sleep_s)
    return os.getpid()


def parallelism(n: int = 2_000_000) -> float:
    """How much work 2 busy processes got done at once relative to 1 (2.0: two free cores),
    measured now: what a shared machine allows 2 worker processes at this moment."""
    import multiprocessing

    one = min(_burn(n) for _ in range(3))  # the best of 3 each: the machine's noise
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        # Both started and idle (two sleeps answered by two processes), so that the two
        # loops below run one in each.
        while len(set(pool.map(_pid_after, [0.2, 0.2], chunksize=1))) < 2:
            pass
        two = min(max(pool.map(_burn, [n, n], chunksize=1)) for _ in range(3))
    return 2 * one / two
