"""benchmarks/error_model.py on a tiny run: one row per error model asked for, stated."""

from __future__ import annotations

import pytest

from tests.helpers import load_benchmark


@pytest.mark.slow  # about 10 s: eight global solves
def test_rows_state_their_error(capsys) -> None:
    bench = load_benchmark("error_model")
    assert bench.main(["--rows", "0,14", "--frames", "1", "--split-frames", "1"]) == 0
    rows = [r.split("|")[1:-1] for r in capsys.readouterr().out.splitlines()
            if r.startswith("| ") and "kernel" not in r]
    assert [r[0].strip() for r in rows] == ["0", "14"]
    white, sines = ([c.strip() for c in r] for r in rows)
    assert white[1:7] == ["white", "–", "–", "all", "0.1", "–"]
    assert sines[1] == "4 sinusoids" and sines[4] == "all"
    assert white[8] == "4" and white[-1] == "0"   # one frame per family, none failed
    assert 0.0 <= float(white[12]) <= 100.0        # global count right (%)
