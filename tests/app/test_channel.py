"""The worker process on a pipe (rodforce.app.channel), with standard-library jobs so that a
spawned process can run them without importing the tests."""

from __future__ import annotations

import math
import multiprocessing
import operator
import os
import signal
import threading
import time
from concurrent.futures.process import BrokenProcessPool

import pytest

from rodforce.app.channel import ProcessChannel, RemoteTraceback


@pytest.fixture
def channel():
    ch = ProcessChannel(multiprocessing.get_context("spawn"))
    yield ch
    ch.shutdown(wait=True)


def test_replies_come_back_to_their_own_jobs_in_order(channel):
    futs = [channel.submit(operator.add, i, 10) for i in range(20)]
    assert [f.result(timeout=60) for f in futs] == [i + 10 for i in range(20)]
    assert channel.submit(os.getpid).result(timeout=60) == channel.process.pid != os.getpid()


def test_an_exception_reaches_the_job_with_the_workers_traceback(channel):
    fut = channel.submit(math.sqrt, -1.0)
    with pytest.raises(ValueError, match="math domain error") as info:
        fut.result(timeout=60)
    assert isinstance(info.value.__cause__, RemoteTraceback)
    assert "Traceback" in str(info.value.__cause__)
    assert channel.submit(math.sqrt, 4.0).result(timeout=60) == 2.0  # the process lives on


def test_a_result_that_does_not_pickle_fails_its_job_only(channel):
    with pytest.raises(RuntimeError, match="result could not be sent back"):
        channel.submit(threading.Lock).result(timeout=60)
    with pytest.raises(TypeError):  # a job that does not pickle fails here, unsent
        channel.submit(operator.add, threading.Lock(), 1).result(timeout=60)
    assert channel.submit(operator.mul, 6, 7).result(timeout=60) == 42


def test_a_killed_process_fails_its_jobs_and_refuses_more(channel):
    assert channel.submit(operator.add, 1, 1).result(timeout=60) == 2
    running = channel.submit(time.sleep, 30)
    waiting = channel.submit(operator.add, 2, 2)
    time.sleep(0.2)
    os.kill(channel.process.pid, signal.SIGKILL)
    for fut in (running, waiting):
        with pytest.raises(BrokenProcessPool):
            fut.result(timeout=30)
    with pytest.raises(BrokenProcessPool):
        channel.submit(operator.add, 3, 3)


def test_shutdown_answers_what_was_sent_then_the_process_ends():
    ch = ProcessChannel(multiprocessing.get_context("spawn"))
    fut = ch.submit(operator.add, 20, 22)
    ch.shutdown(wait=True)
    assert fut.result(timeout=0) == 42
    assert ch.process.exitcode == 0
    with pytest.raises((RuntimeError, BrokenProcessPool)):
        ch.submit(operator.add, 1, 2)
