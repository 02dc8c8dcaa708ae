"""benchmarks/detectability.py on a tiny run: a table whose counts add up."""

from __future__ import annotations

import pytest

from tests.helpers import load_benchmark


def test_rows_add_up(capsys) -> None:
    bench = load_benchmark("detectability")
    assert bench.main(["--method", "global", "--family", "three_forces,planar",
                       "--frames", "2", "--seed", "4345"]) == 0
    rows = [r.split("|")[1:-1] for r in capsys.readouterr().out.splitlines()
            if r.startswith("| ") and "family" not in r]
    assert [r[0].strip() for r in rows] == ["three_forces", "planar", "all"]
    frames = [int(r[2]) for r in rows]
    below = [int(r[4]) for r in rows]
    assert frames == [2, 2, 4] and below[2] == below[0] + below[1]
    for r in rows:
        right = float(r[3]) / 100 * int(r[2])
        assert 0 <= int(r[4]) <= int(r[2]) - round(right)  # a frame below the noise is missed


def test_unknown_family_is_refused() -> None:
    bench = load_benchmark("detectability")
    with pytest.raises(SystemExit):
        bench.main(["--family", "spiral"])
