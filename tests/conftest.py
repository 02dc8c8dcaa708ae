"""Shared fixtures: simulated cases are generated once per session (fixed seeds)."""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import functools  # noqa: E402

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# CI (``.ci/run``) runs the property tests on hypothesis's fixed example sequence, so a
# submission is judged on the examples it was run with; local runs keep drawing new ones
# (that is how the rotation bug in the 3D friction fit was found).
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("HYPOTHESIS_PROFILE"):
    settings.load_profile(os.environ["HYPOTHESIS_PROFILE"])


@pytest.fixture(scope="session", autouse=True)
def _compiled() -> None:
    """The search kernels compiled (or loaded from numba's cache) before any app starts:
    a first compile takes about a minute, longer than an app's readiness wait."""
    from rodforce.solver import search

    search.warm_up()


@pytest.fixture
def other_fits(monkeypatch):
    """``[n]``: the fits of the other point order made so far (the point-order check's
    ``input_checks.estimate_known`` makes only those: the given order's fit is the
    method's own)."""
    from rodforce.solver.methods import input_checks

    count = [0]
    real = input_checks.estimate_known

    def counting(*args, **kwargs):
        count[0] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(input_checks, "estimate_known", counting)
    return count


@functools.cache
def cached_cases(seed: int, count: int, family: str, n_forces: int | None = None) -> tuple:
    from rodforce.solver.evaluation.synthetic import make_cases

    kw = {} if n_forces is None else {"n_forces": n_forces}
    return tuple(make_cases(seed, count, family=family, **kw))


@pytest.fixture(scope="session")
def cases():
    """``cases(seed, count, family, n_forces=None)`` -> tuple of synthetic cases (cached)."""
    return cached_cases
