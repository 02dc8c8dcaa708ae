"""The README's Python quick starts run as written and print what the README says."""

from __future__ import annotations

import contextlib
import io
import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run_block(after: str) -> tuple[str, list[str]]:
    """The README's text, and the lines printed by its first ``python`` block after the
    words ``after``, run from the repository's root."""
    text = (ROOT / "README.md").read_text()
    block = re.search(after + r"[^`]*```python\n(.*?)```", text, re.S).group(1)
    out = io.StringIO()
    cwd = os.getcwd()
    try:
        os.chdir(ROOT)
        with contextlib.redirect_stdout(out):
            exec(compile(block, "README.md", "exec"), {})
    finally:
        os.chdir(cwd)
    return text, out.getvalue().splitlines()


def test_python_quick_start_runs_as_written() -> None:
    text, lines = _run_block(r"\*\*Python\*\*:")
    assert [ln.split(":")[0] for ln in lines] == ["47.6 mm", "90.2 mm"]
    assert "70.8 mN" in lines[0] and "139.4 mN" in lines[1]
    assert "It prints 70.8 mN at 47.6 mm and 139.4 mN at 90.2 mm" in text


def test_python_sequence_quick_start_runs_as_written() -> None:
    _, lines = _run_block(r"\*\*Python sequences\*\*:")
    assert [ln.split(" ")[0] for ln in lines[:12]] == [str(i) for i in range(12)]
    assert lines[-1].endswith("live") and not lines[-1].startswith("0 tracks")
