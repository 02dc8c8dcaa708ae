"""Property tests of the linear model and the known method (hypothesis).

These check invariances that must hold whatever the mechanics: they do not compare
the model with itself for accuracy (that is test_accuracy.py, against the simulator).
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from rodforce.app.schemas import EstimateRequest
from rodforce.solver.methods.estimate import build_model, estimate
from rodforce.solver.problem import Contacts, Friction, Problem

L = 200.0
N = 300


def bent_shape(a1: float, a2: float, curl: float) -> np.ndarray:
    """A smooth planar curve, tip to base (mm), with a known length L."""
    s = np.linspace(0.0, L, N)
    u = (L - s) / L
    theta = a1 * u**2 + a2 * u**3 + curl * np.sin(np.pi * u)
    ds = np.diff(s)
    t = np.stack([np.cos(theta), np.sin(theta)], 1)
    pts = np.zeros((N, 2))
    # integrate from the base (origin) toward the tip
    for i in range(N - 2, -1, -1):
        pts[i] = pts[i + 1] - 0.5 * (t[i] + t[i + 1]) * ds[i]
    return pts


def problem_for(points: np.ndarray, positions=(20.0, 90.0), **kw) -> Problem:
    return Problem(
        points_mm=points,
        stiffness_table=np.array([[0.0, 600.0]]),
        contacts=Contacts(known_positions_mm=positions),
        friction=kw.pop("friction", Friction(0.3)),
        method="known",
        **kw,
    )


def forces(result) -> np.ndarray:
    return np.array([f.force_mN for f in result.forces])


shapes = st.tuples(
    st.floats(-0.4, 0.4), st.floats(-0.3, 0.3), st.floats(-0.15, 0.15)
).map(lambda a: bent_shape(*a))

SETTINGS = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def test_straight_unloaded_gives_zero_force() -> None:
    s = np.linspace(0, L, N)
    for direction in (np.array([1.0, 0.0]), np.array([0.6, -0.8])):
        pts = s[:, None] * direction[None, :] + np.array([3.0, -7.0])
        res = estimate(problem_for(pts))
        assert np.max(np.abs(forces(res))) < 1e-6
    pts3 = s[:, None] * np.array([0.0, 0.6, 0.8])[None, :]
    res = estimate(problem_for(pts3))
    assert np.max(np.abs(forces(res))) < 1e-6


@SETTINGS
@given(shapes, st.floats(0, 2 * np.pi), st.tuples(st.floats(-500, 500), st.floats(-500, 500)))
@example(bent_shape(0.0, 0.0, 1e-5), 1.0, (0.0, 0.0))  # CI found: near-flat tangential valley
def test_rigid_motion_rotates_forces(points, angle, shift) -> None:
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s], [s, c]])
    base = estimate(problem_for(points))
    moved = estimate(problem_for(points @ R.T + np.asarray(shift)))
    # The fit itself is equivariant to rounding: the residual must not move.
    assert abs(moved.rms_residual_mm - base.rms_residual_mm) <= 1e-6 * base.rms_residual_mm + 1e-9
    # 1 µN floor on the forces: on a nearly straight wire (forces ~1e-3 mN) a tangential
    # load barely bends it, so the objective is flat to ~1e-15 along the tangential parts
    # inside the friction cone and the QP may stop anywhere in that valley.
    tol = 1e-3 + 1e-6 * np.abs(forces(base)).max()
    np.testing.assert_allclose(forces(moved), forces(base) @ R.T, atol=tol)
    for a, b in zip(base.forces, moved.forces, strict=True):
        assert abs(a.normal_mN - b.normal_mN) < tol
        assert abs(a.tangential_mN - b.tangential_mN) < tol


@SETTINGS
@given(shapes, st.floats(0, 2 * np.pi), st.floats(0, np.pi))
# Normals aimed by the unconstrained fit clamped both forces to zero here (fixed by
# starting from the normal-plane fit, rodforce.solver.fit.support_fit._normal_plane_fit).
@example(bent_shape(0.1, -0.4, 1e-5), 0.0, 1.0)
@example(bent_shape(0.01, -0.15, 1e-3), np.pi, 1.0)
# Straight to 1e-159 mm: the normal equations held subnormal numbers the QP could not scale.
@example(bent_shape(0.0, 1.1858329669824291e-160, 0.0), 0.0, 0.0)
def test_rigid_rotation_in_3d(points, yaw, pitch) -> None:
    p3 = np.column_stack([points, np.zeros(len(points))])
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    R = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]) @ np.array(
        [[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]]
    )
    base = estimate(problem_for(p3))
    moved = estimate(problem_for(p3 @ R.T))
    # 1 µN floor: on a nearly straight wire the forces are ~1e-3 mN and the 3D friction
    # cone's normal direction is then arbitrary (no equivariant choice exists).
    tol = 1e-3 + 1e-5 * np.abs(forces(base)).max()
    np.testing.assert_allclose(forces(moved), forces(base) @ R.T, atol=tol)


def _request(points: np.ndarray, **centerline) -> EstimateRequest:
    return EstimateRequest.model_validate(
        {
            "centerline": {"points": points.tolist(), **centerline},
            "instrument": {"bending_stiffness_Nmm2": 600.0},
            "contacts": {"known_positions_mm": [20.0, 90.0]},
            "friction": {"coefficient": 0.3},
        }
    )


@SETTINGS
@given(shapes)
def test_point_order_does_not_matter(points) -> None:
    a = estimate(_request(points, order="tip_to_base").to_problem())
    b = estimate(_request(points[::-1], order="base_to_tip").to_problem())
    np.testing.assert_allclose(forces(a), forces(b), rtol=1e-9, atol=1e-9)


@SETTINGS
@given(shapes, st.floats(0.05, 1.0))
def test_pixels_with_spacing_equal_mm(points, spacing) -> None:
    a = estimate(_request(points).to_problem())
    b = estimate(_request(points / spacing, units="px", pixel_spacing_mm=spacing).to_problem())
    np.testing.assert_allclose(forces(a), forces(b), rtol=1e-7, atol=1e-7)


@SETTINGS
@given(shapes, st.lists(st.floats(0.0, 180.0), min_size=2, max_size=3, unique=True))
def test_superposition_of_force_columns(points, positions) -> None:
    """Several forces superpose: A of a support is the stack of single-force blocks."""
    model = build_model(problem_for(points))
    lin = model.first_linearization()
    s = np.sort(np.asarray(positions))
    A = model.design(lin, s)
    blocks = np.hstack([model.design(lin, s[k : k + 1]) for k in range(len(s))])
    np.testing.assert_allclose(A, blocks, rtol=0, atol=1e-12)
