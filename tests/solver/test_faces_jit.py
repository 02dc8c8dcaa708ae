"""The compiled face enumeration (solver/fit/faces_jit.py) against batch_qp's numpy path:
the same best face, value and forces on random supports of every shape and rule."""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.constraints.friction import SlidingDirection
from rodforce.solver.fit import batch_qp


@pytest.mark.parametrize("K,d", [(1, 2), (2, 2), (3, 2), (2, 3), (3, 3)])
@pytest.mark.parametrize("mu", [None, 0.0, 0.3])
@pytest.mark.parametrize("sliding", ["unknown", "inserting", "none"])
def test_compiled_faces_equal_numpy(K, d, mu, sliding, monkeypatch):
    rng = np.random.default_rng(100 * K + 10 * d + (mu is None))
    n, B = K * d, 200
    A = rng.standard_normal((B, 3 * n, n)).cumsum(1)
    H = A.transpose(0, 2, 1) @ A
    g = np.einsum("bmn,bm->bn", A, rng.standard_normal((B, 3 * n)) * 3)
    t = rng.standard_normal((B, K, d))
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    Q = batch_qp.block_frames(t)
    Hl = Q.transpose(0, 2, 1) @ H @ Q
    gl = (Q.transpose(0, 2, 1) @ g[..., None])[..., 0]
    signs, relax = SlidingDirection(sliding).signs(), d == 3 and bool(mu)
    got = batch_qp.solve_faces(Hl, gl, K, d, mu, signs, relax)
    monkeypatch.setattr(batch_qp, "COMPILED_FROM", 10**9)
    want = batch_qp.solve_faces(Hl, gl, K, d, mu, signs, relax)
    fin = np.isfinite(want[0])
    assert fin.any() and np.array_equal(fin, np.isfinite(got[0]))
    scale = np.abs(want[0][fin]).max()
    np.testing.assert_allclose(got[0][fin], want[0][fin], rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-10 * np.abs(want[1]).max())
    assert np.array_equal(got[2], want[2])
