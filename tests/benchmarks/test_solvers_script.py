"""benchmarks/solvers.py on one frame with two solvers: tables, residuals, Clarabel."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _load(name: str):
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", ROOT / "benchmarks" /
                                                  f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def bench():
    return _load("solvers")


@pytest.fixture(scope="module")
def results(bench):
    frames = bench.make_frames({"planar": 1})
    return bench.run_benchmark(frames, {"clarabel", "osqp"}, ("relaxation", "friction"),
                               friction_cap=4)


def _table(text: str, title: str) -> list[list[str]]:
    """Header and rows of the Markdown table that follows the heading ``title``."""
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("## ") and title in ln)
    rows = []
    for ln in lines[start + 1:]:
        if ln.startswith("## "):
            break
        if ln.startswith("|") and not ln.startswith("|---"):
            rows.append([c.strip() for c in ln.strip().strip("|").split("|")])
    return rows


def test_tables_have_qpbenchmark_columns_and_clarabel_succeeds(bench, results):
    text = bench.report(results, "python benchmarks/solvers.py (test)", {"clarabel", "osqp"},
                        [])
    # every part and level has a table with exactly the declared columns
    for heading in [h for h in text.splitlines() if h.startswith("## (")]:
        header, *rows = _table(text, heading[3:])
        assert tuple(header) == bench.TABLE_COLUMNS, heading
        assert rows, heading
        solvers = {(r[0], r[1]) for r in rows}
        assert ("clarabel", "qpsolvers") in solvers and ("osqp", "qpsolvers") in solvers
        for r in rows:
            assert 0 <= float(r[4]) <= 100  # success (%)
            assert float(r[5]) >= 1.0 - 1e-12  # runtime normalized to the best row
        if "relaxation" in heading:
            direct = next(r for r in rows if r[:2] == ["clarabel", "direct"])
            assert direct[2] == "socp" and float(direct[4]) == 100.0, heading
            # residuals of the direct Clarabel solve are within the level's tolerance
            eps = 1e-4 if "low" in heading else 1e-8
            assert all(float(v) <= eps for v in direct[7:10]), direct
        clar = [r for r in rows if r[0] == "clarabel" and r[1] == "qpsolvers"]
        assert clar and all(float(r[4]) == 100.0 for r in clar), heading
    assert "| osqp | cvxpy | penalized qp |" in text  # the form convex gives QP-only solvers


def test_runs_are_validated_against_the_reference(bench, results):
    runs = results.runs
    assert {r.part for r in runs} == {"relaxation", "friction"}
    assert {r.level for r in runs} == set(bench.LEVELS)
    for r in runs:
        if r.success:  # a success is found, in time, and close to the reference cost
            assert r.found and r.runtime_ms <= r.limit_ms
            assert r.cost_error <= bench.LEVELS[r.level] and r.primal <= bench.LEVELS[r.level]
    # the friction QPs are those solve_small_qp really posed: 2 forces -> 4 unknowns
    sizes = {len(q.q) for _, q in bench.friction_qps(bench.make_frames({"planar": 1})[0], 4)}
    assert sizes <= {2, 4, 6} and sizes


def test_summaries_follow_qpbenchmark(bench):
    # shifted geometric mean: exp(mean log(v + s)) - s
    assert bench.shm([1.0, 4.0], 1.0) == pytest.approx(np.sqrt(2.0 * 5.0) - 1.0)

    def run(solver, ms, found, **kw):
        return bench.Run("relaxation", "socp", "cvxpy", solver, "low", "p", found, ms,
                         primal=0.0, cost_error=0.0, **kw).validate(1e-4, 2.0)

    runs = [run("a", 5.0, True), run("a", 5.0, True), run("b", 1.0, True),
            run("b", 30.0, False, note="error")]
    rows = {r["solver"]: r for r in bench.summarize(runs, "relaxation", "low")}
    assert rows["a"]["success"] == 100 and rows["b"]["success"] == 50
    # the failure counts at the time limit (2000 ms), so b is slower than a
    assert rows["a"]["runtime_rel"] == 1.0 and rows["b"]["runtime_rel"] > 10
    late = run("c", 2500.0, True)
    assert not late.found and not late.success  # past the time limit: a failure


def test_isolated_kills_a_hung_solve(bench):
    import time

    assert bench.isolated(sum, [1, 2, 3], timeout_s=5.0) == 6
    t0 = time.perf_counter()
    assert bench.isolated(time.sleep, 30.0, timeout_s=0.3) is None
    assert time.perf_counter() - t0 < 15.0  # killed, not slept for 30 s
    with pytest.raises(RuntimeError, match="ZeroDivisionError"):
        bench.isolated(divmod, 1, 0, timeout_s=5.0)
