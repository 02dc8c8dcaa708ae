"""The inner cones' prepared QPs (solver/fit/inner_cones.py) against ScaledQP.solve."""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.constraints.friction import FrictionCone, SlidingDirection
from rodforce.solver.fit.inner_cones import InnerCones
from rodforce.solver.fit.small_qp import ScaledQP


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("sliding", ["unknown", "inserting", "none"])
@pytest.mark.parametrize("mu", [0.3, None])
def test_prepared_rows_give_the_same_solution(d, sliding, mu) -> None:
    rng = np.random.default_rng(d * 10 + len(sliding))
    friction, rule = FrictionCone(mu), SlidingDirection(sliding)
    for K in (1, 2, 3):
        M = rng.normal(size=(30, K * d)) * rng.uniform(0.01, 3.0, size=K * d)
        H = M.T @ M
        g = H @ (rng.normal(size=K * d) * 50) + M.T @ rng.normal(size=30)
        t = rng.normal(size=(K, d))
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        qp = ScaledQP.of(H, g)
        for sign in rule.signs():
            rows = rule.linear_rows(t, sign)
            cones = InnerCones(qp, t, friction, rows)
            for _ in range(3):
                U = rng.normal(size=(K, d))
                U -= np.einsum("kd,kd->k", U, t)[:, None] * t
                U /= np.linalg.norm(U, axis=1, keepdims=True)
                got, G, h = cones.solve(U)
                Gf, hf = friction.linear_rows(t, U)
                Gs, hs, A, b = rows
                want = qp.solve(np.vstack([Gf, Gs]), np.concatenate([hf, hs]), A, b)
                np.testing.assert_array_equal(G, np.vstack([Gf, Gs]))
                np.testing.assert_array_equal(h, np.concatenate([hf, hs]))
                assert got.backend == want.backend
                assert (got.x is None) == (want.x is None)
                if want.x is not None:
                    np.testing.assert_array_equal(got.x, want.x)
                    assert got.objective == want.objective
