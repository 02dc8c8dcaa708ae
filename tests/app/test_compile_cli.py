"""``rodforce compile``: the search kernels compiled into numba's cache before any process
needs them (``make`` and the Docker build call it)."""

from __future__ import annotations

from rodforce.app import cli
from rodforce.solver import jit


def test_compile_fills_the_cache_and_says_so(capsys):
    assert cli.main(["compile"]) == 0
    err = capsys.readouterr().err
    assert "search kernels are in numba's cache" in err


def test_compile_without_a_cache_folder_exits_1_naming_the_setting(monkeypatch, capsys):
    monkeypatch.setattr(jit, "CACHED", False)
    assert cli.main(["compile"]) == 1
    assert "NUMBA_CACHE_DIR" in capsys.readouterr().err
