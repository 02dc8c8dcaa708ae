"""Friction (iii) and non-cancelling tangential forces / sliding direction (iv).

Friction ``|F_t| ≤ μ |F_n|`` with ``F_t = F·t̃`` the part along the instrument
tangent at the contact and ``F_n`` the rest. The set is not convex: in 2D it is a
bowtie (one convex cone per side of the wire), in 3D the outside of a cone around
the tangent. Every backend handles it the same way: it is stated for a chosen
unit normal direction ``u ⊥ t̃`` as the convex cone
``|t̃·F| ≤ μ u·F``, which implies the true constraint because ``u·F ≤ |F_n|``.
In 2D ``u = ±n`` and both sides are enumerated (exact). In 3D ``u`` is the normal
direction of the previous iterate and is updated until it stops moving; each
update keeps the previous solution feasible, so the objective never increases.

The search methods add two more statements of the same set:
- ``convex`` (``solver/relaxation.py``): a convex relaxation on the candidate grid,
  ``u_j ≥ |F_n,j|`` and ``|F_t,j| ≤ mu u_j`` with the sparsity penalty on ``u_j`` — the
  penalty equals ``|F_n|`` inside the friction set and charges tangential force beyond
  it at ``1/mu`` per mN, in 2D and 3D alike; the chosen support is then fitted exactly
  here (inner cones).
- ``paper`` (``solver/gauss_newton.py``): the inner cone for a chosen ``u``, linearized
  in ``[F, s]`` for each Gauss–Newton step (the tangent moves with s).
:meth:`FrictionCone.cvxpy_rows` / :meth:`SlidingDirection.cvxpy_rows` state the cone and
the sign rule for many forces at once with Parameters (DPP), for compiled problems.

Rows act on stacked forces ``x = [F_1, ..., F_K]`` of shape (K*d,) in mN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def block_rows(vectors: np.ndarray) -> np.ndarray:
    """(K, K*d) matrix whose row k holds ``vectors[k]`` in block k."""
    K, d = vectors.shape
    M = np.zeros((K, K * d))
    for k in range(K):
        M[k, k * d : (k + 1) * d] = vectors[k]
    return M


def tangential_normal(forces: np.ndarray, tangents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangential parts (K,) and normal vectors (K, d) of forces (K, d) mN."""
    ft = np.einsum("kd,kd->k", forces, tangents)
    return ft, forces - ft[:, None] * tangents


@dataclass(frozen=True)
class FrictionCone:
    """``|F_t| ≤ mu |F_n|`` per force; ``mu=None`` leaves F_t unbounded."""

    mu: float | None
    name: str = "friction"

    def linear_rows(
        self, tangents: np.ndarray, normal_dirs: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Inner convex cone for chosen normal directions, as ``G x ≤ h``.

        Parameters
        ----------
        tangents, normal_dirs : ndarray, shape (K, d)
            Unit tangent and chosen unit normal direction at each contact.
        """
        K, d = tangents.shape
        if self.mu is None:
            return np.zeros((0, K * d)), np.zeros(0)
        T = block_rows(tangents)
        U = block_rows(normal_dirs)
        G = np.vstack([T - self.mu * U, -T - self.mu * U])
        return G, np.zeros(2 * K)

    def cvxpy(self, F, tangents: np.ndarray, normal_dirs: np.ndarray) -> list:
        """The same cone as CVXPY constraints on a (K, d) variable ``F``."""
        if self.mu is None:
            return []
        ft = [F[k] @ tangents[k] for k in range(len(tangents))]
        fn = [F[k] @ normal_dirs[k] for k in range(len(tangents))]
        return [c for k in range(len(ft)) for c in (ft[k] <= self.mu * fn[k],
                                                    -ft[k] <= self.mu * fn[k])]

    def cvxpy_rows(self, F, tangents, normal_dirs) -> list:
        """The inner cone for many forces at once, in a form CVXPY can re-solve (DPP).

        ``F`` is a (M, d) CVXPY expression; ``tangents`` and ``normal_dirs`` are (M, d)
        arrays or CVXPY Parameters (per-frame data of a compiled problem). States
        ``|t_j·F_j| ≤ mu u_j·F_j`` for every row j with two vector inequalities.
        """
        import cvxpy as cp

        if self.mu is None:
            return []
        ft = cp.sum(cp.multiply(tangents, F), axis=1)
        fu = cp.sum(cp.multiply(normal_dirs, F), axis=1)
        return [ft <= self.mu * fu, -ft <= self.mu * fu]

    def violation(self, forces: np.ndarray, tangents: np.ndarray) -> float:
        """Largest ``|F_t| − mu |F_n|`` over the forces (mN), 0 when satisfied."""
        if self.mu is None or len(forces) == 0:
            return 0.0
        ft, fn = tangential_normal(forces, tangents)
        return float(max(0.0, np.max(np.abs(ft) - self.mu * np.linalg.norm(fn, axis=1))))

    def feasible(self, forces: np.ndarray, tangents: np.ndarray, tol_mN: float = 1e-6) -> bool:
        return self.violation(forces, tangents) <= tol_mN


@dataclass(frozen=True)
class SlidingDirection:
    """All tangential parts share one sign (iv).

    ``inserting``: F_t ≥ 0 (friction resists the wire moving toward its tip, and t
    points toward the base); ``retracting``: F_t ≤ 0; ``none``: F_t = 0;
    ``unknown``: one common sign, both tried and the better kept.
    """

    sliding: str = "unknown"
    name: str = "sliding"

    def signs(self) -> list[int]:
        """Signs of F_t to try: +1, -1 or 0 (zero tangential part)."""
        return {"inserting": [1], "retracting": [-1], "none": [0], "unknown": [1, -1]}[
            self.sliding
        ]

    def linear_rows(
        self, tangents: np.ndarray, sign: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``G x ≤ h`` and ``A x = b`` for one sign: (G, h, A, b)."""
        K, d = tangents.shape
        T = block_rows(tangents)
        empty = np.zeros((0, K * d))
        if sign == 0:
            return empty, np.zeros(0), T, np.zeros(K)
        return -sign * T, np.zeros(K), empty, np.zeros(0)

    def cvxpy(self, F, tangents: np.ndarray, sign: int) -> list:
        ft = [F[k] @ tangents[k] for k in range(len(tangents))]
        if sign == 0:
            return [f == 0 for f in ft]
        return [sign * f >= 0 for f in ft]

    def cvxpy_rows(self, F, tangents, sign: int) -> list:
        """One sign for many forces at once (DPP form): ``sign · t_j·F_j ≥ 0`` (or ``= 0``).

        ``F`` is a (M, d) CVXPY expression, ``tangents`` a (M, d) array or Parameter.
        """
        import cvxpy as cp

        ft = cp.sum(cp.multiply(tangents, F), axis=1)
        if sign == 0:
            return [ft == 0]
        return [sign * ft >= 0]

    def violation(self, forces: np.ndarray, tangents: np.ndarray) -> float:
        """mN by which the tangential parts break the rule (0 when satisfied)."""
        if len(forces) == 0:
            return 0.0
        ft = np.einsum("kd,kd->k", forces, tangents)
        if self.sliding == "none":
            return float(np.max(np.abs(ft)))
        if self.sliding == "inserting":
            return float(max(0.0, -ft.min()))
        if self.sliding == "retracting":
            return float(max(0.0, ft.max()))
        return float(min(max(0.0, -ft.min()), max(0.0, ft.max())))

    def feasible(self, forces: np.ndarray, tangents: np.ndarray, tol_mN: float = 1e-6) -> bool:
        return self.violation(forces, tangents) <= tol_mN
