"""benchmarks/accuracy.py end to end on a tiny run: the report has the paper's Table I."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.helpers import load_benchmark


@pytest.fixture(scope="module")
def accuracy():
    return load_benchmark("accuracy")


def test_known_report_has_table_one(accuracy, tmp_path, capsys):
    from rodforce.solver.evaluation.scoring import Summary

    code = accuracy.main(["--method", "known,no_such_method", "--family", "planar",
                          "--noise", "0.1", "--frames", "2", "--out", str(tmp_path)])
    assert code == 0
    report = (tmp_path / "accuracy.md").read_text()
    assert report.strip() == capsys.readouterr().out.strip()
    # every Table I row, with a mean and five numbers
    for row in Summary().table():
        line = next(ln for ln in report.splitlines() if ln.startswith(f"| {row} |"))
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert len(cells) == 7
        assert all(np.isfinite(float(c)) for c in cells[1:]), line
    head = next(ln for ln in report.splitlines() if ln.startswith("| known |"))
    cells = [c.strip() for c in head.strip("|").split("|")]
    # known positions: count always right, no position error, 2 frames, none failed
    assert cells[5] == "100" and float(cells[4]) == 0.0
    # magnitude intervals are scored; positions were given, so they have none
    assert 0 <= float(cells[6]) <= 100 and cells[7] == "–"
    assert cells[9:] == ["2", "0"]
    assert 0 < float(cells[8]) < 5000  # median ms per frame
    assert "no_such_method" in report and "not registered" in report
    records = json.loads((tmp_path / "accuracy.json").read_text())
    assert len(records) == 2 and {r["method"] for r in records} == {"known"}
    for png in ("accuracy_errors_by_tier.png", "accuracy_time_count.png"):
        assert (tmp_path / png).stat().st_size > 10_000


def test_tiers_parse_and_noise_is_per_frame(accuracy):
    tiers = [accuracy.Tier.parse(t) for t in accuracy.ALL_TIERS]
    assert [t.label for t in tiers] == list(accuracy.ALL_TIERS)
    assert tiers[-1].correlated and tiers[-1].sigma_mm == pytest.approx(0.1)
    with pytest.raises(ValueError, match="^--noise"):
        accuracy.Tier.parse("loud")
    # the noisy view of a frame does not depend on what else is run
    a = accuracy.noise_rng(1, "planar", tiers[2], 3).normal(size=4)
    b = accuracy.noise_rng(1, "planar", tiers[2], 3).normal(size=4)
    c = accuracy.noise_rng(1, "planar", tiers[3], 3).normal(size=4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_run_all_lists_and_records_environment():
    run_all = load_benchmark("run_all")
    lines = "\n".join(run_all.environment_lines("python x.py --quick"))
    for needle in ("date:", "python 3", "numpy ", "cvxpy ", "`python x.py --quick`"):
        assert needle in lines
    assert run_all.main(["--list"]) == 0


def test_a_broken_method_module_does_not_stop_the_others(accuracy, monkeypatch):
    def broken_load():
        raise NameError("name 'MAX_STEPS' is not defined")

    def fake_import(mod):
        if mod == "rodforce.solver.methods.paper":
            raise NameError("name 'MAX_STEPS' is not defined")
        if mod == "rodforce.solver.search.miqp":
            raise ModuleNotFoundError(f"No module named {mod!r}", name=mod)

    monkeypatch.setattr(accuracy._estimate, "load_methods", broken_load)
    monkeypatch.setattr(accuracy.importlib, "import_module", fake_import)
    errors = accuracy.load_methods_safely()
    paper = "rodforce.solver.methods.paper"
    assert list(errors) == [paper] and "MAX_STEPS" in errors[paper]
    accuracy._estimate.load_methods()  # now a no-op: estimate() no longer re-raises
