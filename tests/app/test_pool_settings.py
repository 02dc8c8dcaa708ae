"""The bounded pool and the settings, without HTTP."""

from __future__ import annotations

import asyncio
import threading

import pytest

from rodforce.app.pool import QueueFull, SolverPool
from rodforce.app.settings import Settings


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
