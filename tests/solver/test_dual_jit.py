"""The compiled friction bound (solver/search/dual_jit.py) against the numpy reference of
``bounds.dual_bounds`` and against the exact constrained optimum it must not exceed."""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.constraints.friction import FrictionCone, SlidingDirection
from rodforce.solver.fit.batch_qp import constrained_batch
from rodforce.solver.search.bounds import dual_bounds


def _supports(B: int, K: int, d: int, seed: int):
    rng = np.random.default_rng(seed)
    n = K * d
    A = rng.standard_normal((B, 3 * n, n)).cumsum(1)  # smooth columns, as a rod's design
    H = A.transpose(0, 2, 1) @ A
    g = np.einsum("bmn,bm->bn", A, rng.standard_normal((B, 3 * n)) * 3)
    t = rng.standard_normal((B, K, d))
    return H, g, t / np.linalg.norm(t, axis=-1, keepdims=True)


@pytest.mark.parametrize("K,d", [(2, 2), (3, 2), (2, 3), (3, 3)])
@pytest.mark.parametrize("sliding", ["unknown", "inserting", "none"])
@pytest.mark.parametrize("per_force", [False, True])
def test_compiled_bound_equals_the_numpy_reference(K, d, sliding, per_force):
    H, g, t = _supports(400, K, d, seed=10 * K + d)
    sl = SlidingDirection(sliding)
    ref = dual_bounds(H, g, t, 0.3, sl, per_force=per_force, compiled=False)
    got = dual_bounds(H, g, t, 0.3, sl, per_force=per_force)
    fin = np.isfinite(ref)
    assert np.array_equal(fin, np.isfinite(got)) and fin.mean() > 0.5
    scale = np.max(np.abs(ref[fin]))
    # A common multiplier: the same arithmetic up to rounding. Per force the Newton
    # steps may stop one step apart (both values are valid bounds).
    tol = 1e-6 if per_force else 1e-12
    np.testing.assert_allclose(got[fin], ref[fin], rtol=0, atol=tol * scale)


@pytest.mark.parametrize("sliding", ["unknown", "inserting"])
def test_bound_never_exceeds_the_constrained_optimum(sliding):
    K, d = 2, 2  # 2D: constrained_batch is exact (friction-cone faces)
    H, g, t = _supports(300, K, d, seed=7)
    sl = SlidingDirection(sliding)
    exact = constrained_batch(H, g, t, FrictionCone(0.3), sl)
    assert np.all(exact.exact)
    bound = dual_bounds(H, g, t, 0.3, sl, per_force=True)
    assert np.all(bound <= exact.value + 1e-9 * np.abs(exact.value).max())
    # and it is a useful bound: within 5 % of the optimum's scale on most supports
    close = np.abs(bound - exact.value) <= 0.05 * np.abs(exact.value)
    assert close.mean() > 0.5
