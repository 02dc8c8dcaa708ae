"""benchmarks/sequence.py on a tiny run: one table row per mode, figures that add up."""

from __future__ import annotations

import re

import pytest

from tests.helpers import load_benchmark as _load


@pytest.mark.slow
def test_sequence_benchmark_prints_every_mode(capsys):
    bench = _load("sequence")
    assert bench.main(["--per-scenario", "1", "--frames", "4",
                       "--scenarios", "held_pushed"]) == 0
    out = capsys.readouterr().out
    rows = {m: line for m in bench.MODES for line in out.splitlines()
            if line.startswith(f"| {m} |")}
    assert set(rows) == set(bench.MODES)
    cells = rows["known"].strip("|").split("|")
    assert float(cells[2]) < 1e-6  # the true positions were given
    assert re.search(r"time ratio sequence/single \d", out)
    assert "held_pushed" in out.split("# by scenario")[1]
