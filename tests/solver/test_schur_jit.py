"""The compiled enumeration (solver/search/schur_jit.py) against one dense solve per
support, in d = 1, 2, 3."""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.solver import jit
from rodforce.solver.search.bounds import enumerate_unconstrained


@pytest.fixture(params=["compiled", "numpy"])
def path(request, monkeypatch):
    """Both implementations: the compiled kernels, and the numpy passes taken where numba
    has no writable cache (rodforce.solver.jit)."""
    if request.param == "numpy":
        monkeypatch.setattr(jit, "CACHED", False)
    return request.param


def _system(d: int, M: int, seed: int):
    rng = np.random.default_rng(seed)
    # Smooth columns (cumulative sums), as a rod's design: nearly collinear neighbours.
    A = rng.standard_normal((200, M * d)).cumsum(0)
    y = rng.standard_normal(200) * 5
    return A.T @ A, A.T @ y, float(y @ y)


def _direct(H, g, yy, d, support):
    cols = np.concatenate([np.arange(j * d, (j + 1) * d) for j in support])
    return yy - g[cols] @ np.linalg.solve(H[np.ix_(cols, cols)], g[cols])


@pytest.mark.parametrize("d", [1, 2, 3])
def test_every_support_matches_a_dense_solve(d, path):
    M, spacing = 18, 2.5
    H, g, yy = _system(d, M, seed=d)
    s = np.arange(M, dtype=float)
    en = enumerate_unconstrained(H, g, yy, s, d, (1, 2, 3), spacing)
    for K in (1, 2, 3):
        sup = en[K].supports
        # Every increasing support with all gaps >= spacing, each once, in order.
        want = [t for t in np.ndindex(*(M,) * K)
                if all(s[t[q + 1]] - s[t[q]] >= spacing for q in range(K - 1))]
        assert [tuple(r) for r in sup] == want
        ref = np.array([_direct(H, g, yy, d, t) for t in want])
        np.testing.assert_allclose(en[K].rss, ref, rtol=1e-7, atol=1e-7 * yy)


def test_a_singular_candidate_gets_no_bound(path):
    d, M = 2, 10
    H, g, yy = _system(d, M, seed=5)
    # Candidate 4 a copy of candidate 3: any support holding both is singular.
    P = np.eye(M * d)
    P[8:10] = P[6:8]
    H, g = P @ H @ P.T, P @ g
    en = enumerate_unconstrained(H, g, yy, np.arange(M, dtype=float), d, (2, 3), 1.0)
    for K in (2, 3):
        has = np.array([(3 in r and 4 in r) for r in en[K].supports.tolist()])
        assert np.any(has) and np.all(en[K].rss[has] == -np.inf)
        assert np.all(np.isfinite(en[K].rss[~has]))


def test_expired_deadline_marks_triples_incomplete(path):
    H, g, yy = _system(2, 40, seed=1)
    en = enumerate_unconstrained(H, g, yy, np.arange(40, dtype=float), 2, (2, 3), 1.0,
                                 expired=lambda: True)
    assert not en[3].complete and en[3].rest_bound == -np.inf and len(en[3].rss) == 0
    assert len(en[2].rss) > 0
