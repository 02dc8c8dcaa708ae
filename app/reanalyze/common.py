"""What every part of the re-analysis shares: settings of the run, the tables, its error."""

from __future__ import annotations

from importlib import metadata

from rodforce.errors import InputError

BLAS_ENV = {"OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


TABLES = ("forces", "frames", "errors")


SUFFIXES = (".json", ".jsonl", ".ndjson")


METHODS = ("auto", "known", "paper", "convex", "global")


DEFAULT_CHUNK_FRAMES = 2000


"""Pooled recordings with more frames than this are split into chunks."""


DEFAULT_CHUNK_CONTEXT = 32


"""Frames solved before a chunk's first frame (and discarded) so that its warm starts
and cached polished fits approach the whole run's (docs/reanalyze.md has the numbers)."""


SAFE_SOLVE_ERRORS = (InputError, ArithmeticError, RuntimeError, ValueError)


class ReanalyzeError(Exception):
    """A run that cannot start: no inputs, two inputs with one name, no scheduler, an
    output folder in use. The CLI exits with status 2."""

def _version(pkg: str) -> str:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "not installed"
