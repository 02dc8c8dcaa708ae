"""benchmarks/count_oracle.py on a tiny run: told the truth, the count is always right."""

from __future__ import annotations

from tests.helpers import load_benchmark


def test_told_the_count_is_always_right(capsys) -> None:
    bench = load_benchmark("count_oracle")
    assert bench.main(["--family", "three_forces,planar", "--frames", "2"]) == 0
    out = capsys.readouterr().out
    rows = [[c.strip() for c in r.split("|")[1:-1]] for r in out.splitlines()
            if r.startswith("| ") and "family" not in r]
    assert [(r[0], r[1]) for r in rows] == [
        ("three_forces", "own"), ("three_forces", "told the truth"), ("planar", "own"),
        ("planar", "told the truth"), ("all", "own"), ("all", "told the truth")]
    for r in rows:
        assert int(r[2]) == (4 if r[0] == "all" else 2)
        if r[1] == "told the truth":
            assert float(r[3]) == 100.0
    assert "frames with too few forces:" in out
