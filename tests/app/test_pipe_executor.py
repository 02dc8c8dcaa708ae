"""One worker process behind a pipe (app.pipe_executor): results, errors, a process that
dies, shutdown - what the pool relies on from ``ProcessPoolExecutor``."""

from __future__ import annotations

import multiprocessing
import operator
import os
import signal
import time
from concurrent.futures.process import BrokenProcessPool

import pytest

from rodforce.app import pipe_executor
from rodforce.app.pipe_executor import PipeExecutor

SPAWN = multiprocessing.get_context("spawn")


class Unreadable(Exception):
    """Pickles, but does not unpickle: its constructor wants two arguments."""

    def __init__(self, a, b):
        super().__init__(f"{a} {b}")


def raise_unreadable() -> None:
    raise Unreadable(1, 2)


def return_lambda():
    return lambda: 0  # does not pickle


def echo_size(data: bytes) -> tuple[int, bytes]:
    return len(data), data[-3:]


@pytest.fixture
def ex():
    e = PipeExecutor(SPAWN, exec, ("import os\nos.environ['RODFORCE_TEST_INIT'] = 'yes'\n", {}))
    yield e
    e.shutdown(wait=True)


def test_jobs_run_in_the_process_after_its_initializer(ex):
    assert ex.submit(os.getpid).result(60) == ex.pid != os.getpid()
    assert ex.submit(os.getenv, "RODFORCE_TEST_INIT").result(10) == "yes"
    assert [ex.submit(operator.add, i, 1).result(10) for i in range(5)] == [1, 2, 3, 4, 5]


def test_a_large_job_is_sent_whole(ex):
    data = os.urandom(pipe_executor.INLINE_BYTES + 12345)
    assert ex.submit(echo_size, data).result(60) == (len(data), data[-3:])


def test_errors_come_back_and_the_process_goes_on(ex):
    with pytest.raises(ValueError, match="invalid literal"):
        ex.submit(int, "x").result(60)
    with pytest.raises(RuntimeError, match="reply cannot be read"):
        ex.submit(raise_unreadable).result(10)
    with pytest.raises(RuntimeError, match="result cannot be sent back"):
        ex.submit(return_lambda).result(10)
    assert ex.submit(operator.mul, 6, 7).result(10) == 42


def test_a_process_that_dies_breaks_its_job_and_the_executor(ex):
    pid = ex.submit(os.getpid).result(60)
    running = ex.submit(time.sleep, 30)
    os.kill(pid, signal.SIGKILL)
    with pytest.raises(BrokenProcessPool):
        running.result(20)
    with pytest.raises(BrokenProcessPool):
        ex.submit(os.getpid)


def test_shutdown_ends_the_process_and_refuses_work():
    e = PipeExecutor(SPAWN)
    pid = e.submit(os.getpid).result(60)
    e.shutdown(wait=True)
    assert not e._proc.is_alive() and e._proc.exitcode == 0
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    with pytest.raises(RuntimeError, match="after shutdown"):
        e.submit(os.getpid)


def test_a_job_that_exits_ends_the_process_not_the_caller(ex):
    """``SystemExit`` in a job is not sent back (raised here, on the event loop, it would
    stop the server): the process ends, and the pool reports the job's worker lost."""
    import sys

    with pytest.raises(BrokenProcessPool):
        ex.submit(sys.exit, 3).result(60)
    ex._proc.join(10)
    assert ex._proc.exitcode == 3
