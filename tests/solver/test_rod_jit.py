"""The compiled kernels of solver/model/rod_jit.py against their numpy versions."""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.solver import jit
from rodforce.solver.evaluation.runs import problem_from_case
from rodforce.solver.methods.estimate import build_model
from rodforce.solver.model import rod_jit


@pytest.mark.parametrize(("family", "anchor"), [("planar", "free"), ("planar", "known"),
                                                ("3d", "free"), ("3d", "known")])
def test_compiled_design_equals_numpy(cases, family, anchor, monkeypatch):
    case = cases(303, 1, family)[0]
    points = case.noisy_points(0.1, np.random.default_rng(3))
    model = build_model(problem_from_case(case, points, method="known", anchor=anchor))
    length = float(model.s[-1])
    # Inside, on a node, at both ends and beyond the instrument (a force there bends
    # nothing), and on a re-linearized shape whose tangents are not the first ones.
    s_forces = np.array([0.0, float(model.s[7]), 0.37 * length, length, length + 5.0])
    lin = model.first_linearization()
    lin = model.relinearize(lin.points + 0.05 * np.sin(model.s / 9.0)[:, None])
    if not jit.CACHED:
        pytest.skip("numba has no cache here: the numpy path serves")
    compiled = model.design(lin, s_forces)
    monkeypatch.setattr(jit, "CACHED", False)
    reference = model.design(lin, s_forces)
    assert compiled.shape == reference.shape == (model.n * model.dim, len(s_forces) * model.dim)
    scale = np.abs(reference).max()
    assert scale > 0
    np.testing.assert_allclose(compiled, reference, rtol=0, atol=1e-13 * scale)
    # Forces at the last node and beyond it move nothing.
    d = model.dim
    assert np.all(compiled[:, 3 * d:] == 0.0)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("uniform", [False, True])
def test_compiled_tangents_equal_numpy_gradient(d, uniform):
    rng = np.random.default_rng(11 + d)
    s = np.linspace(0.0, 150.0, 532) if uniform else np.cumsum(rng.uniform(0.2, 0.4, 532))
    points = rng.normal(size=(532, d)).cumsum(0)
    t = np.gradient(points, s, axis=0, edge_order=2)
    reference = t / np.linalg.norm(t, axis=1, keepdims=True)
    np.testing.assert_allclose(rod_jit.unit_tangents(points, s), reference, rtol=0, atol=1e-14)


@pytest.mark.parametrize(("family", "anchor"), [("planar", "free"), ("3d", "known")])
def test_compiled_position_jacobian_equals_numpy(cases, family, anchor, monkeypatch):
    case = cases(305, 1, family)[0]
    points = case.noisy_points(0.1, np.random.default_rng(5))
    model = build_model(problem_from_case(case, points, method="known", anchor=anchor))
    if not jit.CACHED:
        pytest.skip("numba has no cache here: the numpy path serves")
    lin = model.first_linearization()
    s_forces = np.array([0.0, 0.41 * float(model.s[-1]), float(model.s[-1]) + 1.0])
    forces = np.random.default_rng(6).normal(0.0, 30.0, (3, model.dim))
    compiled = model.position_jacobian_s(lin, s_forces, forces)
    monkeypatch.setattr(jit, "CACHED", False)
    reference = model.position_jacobian_s(lin, s_forces, forces)
    assert compiled.shape == reference.shape == (model.n * model.dim, 3)
    np.testing.assert_allclose(compiled, reference, rtol=0,
                               atol=1e-13 * np.abs(reference).max())
    assert np.all(compiled[:, 2] == 0.0)  # beyond the last node: no moment to move
