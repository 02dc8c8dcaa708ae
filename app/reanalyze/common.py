"""What every part of the re-analysis shares: settings of the run, the tables, its error."""

from __future__ import annotations

from importlib import metadata

from rodforce.solver.problem import METHOD_NAMES

BLAS_ENV = {"OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


TABLES = ("forces", "frames", "errors")


SUFFIXES = (".json", ".jsonl", ".ndjson")


METHODS = METHOD_NAMES


DEFAULT_CHUNK_FRAMES = 2000


"""Pooled recordings with more frames than this are split into chunks."""


DEFAULT_CHUNK_CONTEXT = 32


"""Frames given to a chunk before its first answered frame: room for its first centred
windows (``W // 2`` frames) when frames before it are bad."""


class ReanalyzeError(Exception):
    """A run that cannot start: no inputs, two inputs with one name, no scheduler, an
    output folder in use. The CLI exits with status 2."""

def package_version(pkg: str) -> str:
    """The installed version of ``pkg``, or \"not installed\"."""
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "not installed"
