"""benchmarks/speed.py on a tiny run: every row and column of issue 23's table, and the
ratios, printed."""

from __future__ import annotations

import re

import pytest

from tests.helpers import load_benchmark as _load


@pytest.mark.slow
def test_speed_benchmark_prints_every_row(capsys, tmp_path):
    bench = _load("speed")
    saved = tmp_path / "speed.md"
    # a frame limit bounds the three-force searches with a known anchor (seconds each)
    assert bench.main(["--quick", "--time-limit-ms", "300", "--save", str(saved)]) == 0
    out = capsys.readouterr().out
    tables = out.split("\n## ")
    wall, cpu = tables[1], tables[2]
    assert wall.startswith("Wall time") and cpu.startswith("CPU time")
    for dim in ("2D", "3D"):
        for anchor in ("free", "known"):
            (row,) = [ln for ln in wall.splitlines() if ln.startswith(f"| {dim} | {anchor} |")]
            cells = row.strip("|").split("|")[2:]
            assert len(cells) == len(bench.COLUMNS)
            for cell in cells:  # median / p95 of the 2 frames timed
                assert re.match(r" \d+\.\d / \d+\.\d \(n 2[,)]", cell), row
            (row,) = [ln for ln in cpu.splitlines() if ln.startswith(f"| {dim} | {anchor} |")]
            assert all(re.fullmatch(r" \d+\.\d ", c) for c in row.strip("|").split("|")[2:])
    assert "known anchor ÷ free anchor" in out and "paper ÷ global" in out
    assert re.search(r"\| 2D \| held_pushed, 2 timed frames \|.*\d\.\d\d× \(≤ 0\.8", out)
    assert re.search(r"\| 3D \| 3d, 2 timed frames \|", out)
    text = saved.read_text()
    assert text.startswith("# Speed") and "- machine:" in text and "| 3D | known |" in text
