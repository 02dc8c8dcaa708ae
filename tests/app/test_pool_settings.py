"""The bounded pool and the settings, without HTTP."""

from __future__ import annotations

import asyncio
import os
import signal
import threading
import time

import pytest

from rodforce.app.pool import (
    ProcessSpec,
    QueueFull,
    SolverPool,
    WorkerLost,
    WorkerStartFailed,
)
from rodforce.app.settings import Settings, available_cores, cpu_quota


def test_pool_admits_workers_plus_queue_then_refuses():
    counts = []
    pool = SolverPool(1, 2, on_change=lambda r, q: counts.append((r, q)))
    gate = threading.Event()
    futs = [pool.submit(gate.wait, 10) for _ in range(3)]
    with pytest.raises(QueueFull):
        pool.submit(gate.wait, 10)
    gate.set()
    assert [f.result(timeout=5) for f in futs] == [True] * 3
    assert (pool.running, pool.queued) == (0, 0)
    assert max(r for r, _ in counts) == 1 and max(q for _, q in counts) == 2
    pool.submit(lambda: None).result(timeout=5)  # slots were all given back
    pool.shutdown()


def test_a_raising_job_frees_its_slot_and_the_worker_survives():
    pool = SolverPool(1, 0)

    def boom():
        raise MemoryError("pretend")

    for _ in range(3):
        with pytest.raises(MemoryError):
            pool.submit(boom).result(timeout=5)
    assert pool.submit(lambda: 42).result(timeout=5) == 42
    pool.shutdown()


def test_pool_run_reports_queue_wait():
    pool = SolverPool(1, 1)

    async def main():
        return await asyncio.gather(pool.run(lambda: 1), pool.run(lambda: 2))

    (r1, q1), (r2, q2) = asyncio.run(main())
    assert (r1, r2) == (1, 2) and q1 >= 0 and q2 >= 0
    pool.shutdown()
    with pytest.raises(QueueFull):
        pool.submit(lambda: None)


def test_settings_from_env_defaults_and_values():
    s = Settings.from_env({})
    assert s.api_key is None and s.cors_origins == () and s.max_body_mb == 5
    assert s.queue_capacity == 2 * s.workers and s.workers >= 1
    s = Settings.from_env({
        "RODFORCE_API_KEY": "k", "RODFORCE_CORS_ORIGINS": "https://a, https://b",
        "RODFORCE_MAX_BODY_MB": "0.5", "RODFORCE_WORKERS": "3", "RODFORCE_QUEUE_SIZE": "0",
        "RODFORCE_MAX_TIME_LIMIT_MS": "250", "RODFORCE_LOG_LEVEL": "DEBUG",
    })
    assert s.api_key == "k" and s.cors_origins == ("https://a", "https://b")
    assert s.max_body_bytes == 512 * 1024 and s.workers == 3 and s.queue_capacity == 0
    assert s.max_time_limit_ms == 250 and s.log_level == "debug"
    assert Settings.from_env({"RODFORCE_WORKERS": "3"}, workers=5).workers == 5
    assert Settings.from_env({"RODFORCE_API_KEY": ""}).api_key is None


@pytest.mark.parametrize(("var", "value"), [
    ("RODFORCE_WORKERS", "many"), ("RODFORCE_WORKERS", "0"), ("RODFORCE_MAX_BODY_MB", "-1"),
    ("RODFORCE_QUEUE_SIZE", "-2"), ("RODFORCE_LOG_LEVEL", "loud"),
    ("RODFORCE_MAX_NODES", "1.5"),
])
def test_bad_setting_names_the_variable(var, value):
    with pytest.raises(ValueError, match=var):
        Settings.from_env({var: value})


def test_serve_exits_2_on_bad_settings(monkeypatch, capsys):
    from rodforce.app.server import serve

    monkeypatch.setenv("RODFORCE_MAX_BODY_MB", "lots")
    with pytest.raises(SystemExit) as exc:
        serve(port=0)
    assert exc.value.code == 2
    assert "RODFORCE_MAX_BODY_MB" in capsys.readouterr().err


def test_a_waiting_job_that_is_cancelled_frees_its_slot():
    pool = SolverPool(1, 1)
    gate = threading.Event()
    running = pool.submit(gate.wait, 10)
    waiting = pool.submit(lambda: "never")
    assert (pool.running, pool.queued) == (1, 1) and pool.full
    assert waiting.cancel()
    assert (pool.running, pool.queued) == (1, 0)
    later = pool.submit(lambda: "later")  # the cancelled job's slot
    gate.set()
    assert running.result(timeout=5) is True and later.result(timeout=5) == "later"
    pool.shutdown()


def test_a_pool_without_processes_refuses_process_jobs():
    pool = SolverPool(1, 0)
    assert not pool.has_processes and pool.processes() == [
        {"pid": None, "ready": False, "busy": False}]
    with pytest.raises(TypeError, match="no worker processes"):
        pool.submit(os.getpid, in_process=True)
    pool.shutdown()


# -- worker processes, without the service: picklable module-level jobs --------------------
def _warm(delay_s: float) -> dict:
    time.sleep(delay_s)
    return {"pid": os.getpid()}


def _hold(gate: str) -> int:
    while not os.path.exists(gate):
        time.sleep(0.01)
    return os.getpid()


def _wait(cond, timeout_s: float = 60.0) -> None:
    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < timeout_s, "timed out"
        time.sleep(0.01)


def test_process_jobs_wait_for_the_warm_up_and_a_dead_process_is_replaced(tmp_path):
    """A process takes work only once warm; a job whose process is killed under it fails
    with WorkerLost, the next one runs in the seat's new process; thread jobs take the
    same slots."""
    restarts = []
    pool = SolverPool(1, 1, on_restart=restarts.append)
    spec = ProcessSpec(warm=_warm, warm_args=(0.3,))
    starter = threading.Thread(target=pool.start_processes, args=(spec,))
    starter.start()
    try:
        first = pool.submit(os.getpid, in_process=True)  # before any process is warm
        assert pool.queued == 1 and pool.running == 0
        starter.join(60)
        pid = first.result(timeout=60)
        assert pid != os.getpid() and pool.processes() == [
            {"pid": pid, "ready": True, "busy": False}]

        gate = tmp_path / "never"
        held = pool.submit(_hold, str(gate), in_process=True)
        also = pool.submit(lambda: "thread")  # waits for the one seat, like a process job
        _wait(lambda: pool.processes()[0]["busy"])
        assert (pool.running, pool.queued) == (1, 1)
        with pytest.raises(QueueFull):
            pool.submit(os.getpid, in_process=True)
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(WorkerLost, match=f"pid {pid}") as lost:
            held.result(timeout=30)
        assert lost.value.pid == pid and restarts == [0]
        assert also.result(timeout=30) == "thread"
        new = pool.submit(os.getpid, in_process=True).result(timeout=60)
        assert new not in (pid, os.getpid())
        assert pool.processes()[0]["pid"] == new
    finally:
        pool.shutdown()


def _failing_warm() -> dict:
    return {"pid": os.getpid(), "error": "ImportError: no solver here"}


def test_a_start_that_fails_is_reported():
    pool = SolverPool(1, 0)
    with pytest.raises(WorkerStartFailed, match="no solver here"):
        pool.start_processes(ProcessSpec(warm=_failing_warm))
    assert pool.processes()[0]["ready"] is False
    pool.shutdown()


def test_worker_kind_setting():
    assert Settings().worker_kind == "threads"  # built in code: nothing is spawned
    assert Settings.from_env({}).worker_kind == "processes"  # a deployment
    assert Settings.from_env({"RODFORCE_WORKER_KIND": "Threads"}).worker_kind == "threads"
    with pytest.raises(ValueError, match="RODFORCE_WORKER_KIND"):
        Settings.from_env({"RODFORCE_WORKER_KIND": "fibers"})


def test_cores_are_capped_by_a_cgroup_quota(tmp_path):
    v2 = tmp_path / "cpu.max"
    cfs = (tmp_path / "quota", tmp_path / "period")
    assert cpu_quota(v2, cfs) is None  # neither file
    v2.write_text("max 100000\n")
    assert cpu_quota(v2, cfs) is None
    v2.write_text("150000 100000\n")
    assert cpu_quota(v2, cfs) == 1.5
    v2.unlink()
    cfs[0].write_text("-1\n")
    cfs[1].write_text("100000\n")
    assert cpu_quota(v2, cfs) is None
    cfs[0].write_text("200000\n")
    assert cpu_quota(v2, cfs) == 2.0
    assert 1 <= available_cores() <= (os.cpu_count() or 1)


def test_serve_worker_kind_goes_through_the_environment(monkeypatch):
    from rodforce.app import cli, server

    seen = {}
    monkeypatch.delenv("RODFORCE_WORKER_KIND", raising=False)
    monkeypatch.setattr(server, "serve", lambda host, port, workers: seen.update(
        settings=Settings.from_env(workers=workers)))
    assert cli.main(["serve", "--workers", "3", "--worker-kind", "threads"]) == 0
    assert (seen["settings"].workers, seen["settings"].worker_kind) == (3, "threads")
    monkeypatch.delenv("RODFORCE_WORKER_KIND")
    assert cli.main(["serve"]) == 0
    assert seen["settings"].worker_kind == "processes"
