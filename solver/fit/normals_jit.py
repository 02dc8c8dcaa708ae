"""Compiled normal directions of the 3D inner friction cones (numba).

:func:`rodforce.solver.fit.support_fit.constrained_forces` fixes each contact's normal
direction, solves the QP, and re-aims the direction at the result, up to 20 times a
support; the polish and the final fit do this for every support they try. These are
the two small array functions of that loop, operation for operation as their numpy
versions in ``support_fit`` (the same bits: numpy's ``einsum('kd,kd->k')`` adds three
products as (0 + 2) + 1 and ``norm`` as (0 + 1) + 2, and so do these; the tests compare
them), without numpy's per-call cost on (K ≤ 3, d) arrays.
"""

from __future__ import annotations

import numpy as np

from rodforce.solver.jit import njit
from rodforce.solver.model.rod_jit import einsum_dot3


@njit()
def _dot(u: np.ndarray, v: np.ndarray) -> float:
    """``einsum('d,d->')`` in numpy's order for d ≤ 3."""
    if u.shape[0] == 3:
        return einsum_dot3(u[0], u[1], u[2], v[0], v[1], v[2])
    acc = 0.0
    for c in range(u.shape[0]):
        acc += u[c] * v[c]
    return acc


@njit()
def _norm(u: np.ndarray) -> float:
    """``np.linalg.norm`` of a short vector, summed in numpy's order."""
    acc = 0.0
    for c in range(u.shape[0]):
        acc += u[c] * u[c]
    return np.sqrt(acc)


@njit()
def unit_normals(forces: np.ndarray, tangents: np.ndarray, fallback: np.ndarray
                 ) -> np.ndarray:
    """Each force's unit normal part (K, d), ``fallback``'s row where that part is below
    1e-12 mN, made exactly perpendicular to the tangent."""
    K, d = tangents.shape
    out = np.empty((K, d))
    fn = np.empty(d)
    for k in range(K):
        ft = _dot(forces[k], tangents[k])
        for c in range(d):
            fn[c] = forces[k, c] - ft * tangents[k, c]
        nrm = _norm(fn)
        for c in range(d):
            out[k, c] = fn[c] / max(nrm, 1e-300) if nrm > 1e-12 else fallback[k, c]
        ot = _dot(out[k], tangents[k])
        for c in range(d):
            out[k, c] -= ot * tangents[k, c]
        n2 = _norm(out[k])
        for c in range(d):
            out[k, c] = out[k, c] / n2
    return out


@njit()
def any_perpendicular(tangents: np.ndarray) -> np.ndarray:
    """A unit vector (K, d) perpendicular to each tangent: the coordinate axis the
    tangent is least along, its tangential part removed."""
    K, d = tangents.shape
    out = np.empty((K, d))
    for k in range(K):
        j = 0
        for c in range(1, d):
            if abs(tangents[k, c]) < abs(tangents[k, j]):
                j = c
        seed = np.zeros(d)
        seed[j] = 1.0
        st = _dot(seed, tangents[k])
        for c in range(d):
            out[k, c] = seed[c] - st * tangents[k, c]
        n = _norm(out[k])
        for c in range(d):
            out[k, c] = out[k, c] / n
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) both kernels."""
    for d in (2, 3):
        t = np.eye(d)[:1]
        unit_normals(np.ones((1, d)), t, np.eye(d)[1:2])
        any_perpendicular(t)
