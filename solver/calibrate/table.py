"""The ``table`` profile: ``c(s) = Σ_j θ_j hat_j(s)`` on a grid, with a smoothness penalty.

``φ_j`` are the piecewise-linear hats of ``grid_mm`` (default every ≈10 mm over the longest
frame); the penalty ``λ ‖D θ‖²`` takes the second differences of ``c/c_ref`` per (100 mm)²
(``c_ref`` the best constant), weighted relative to the data (``λ = 1``: the penalty's trace
equals the data's), ``λ`` chosen by :func:`_choose_lambda` unless given. Nodes no load
reaches (none distal to their hat) carry no information: they are left out of the solve and
take the nearest informed node's value.
"""

from __future__ import annotations

import numpy as np

from rodforce.solver.calibrate.inputs import ProfileSpec
from rodforce.solver.calibrate.profiles import Estimate, FrameState, bounded_lsq, stacked

DEFAULT_GRID_MM = 10.0
PENALTY_LENGTH_MM = 100.0
LAMBDAS = np.logspace(-8.0, 4.0, 49)


class TableProfile:
    """``c(s) = Σ_j θ_j hat_j(s)`` on a grid, with a smoothness penalty."""

    kind = "table"

    def __init__(self, spec: ProfileSpec, lengths_mm: list[float]):
        if spec.grid_mm is not None:
            self.grid = np.asarray(spec.grid_mm, dtype=float)
        else:
            top = max(lengths_mm)
            self.grid = np.linspace(0.0, top, max(int(np.ceil(top / DEFAULT_GRID_MM)), 1) + 1)
        self.smoothness = spec.smoothness
        self.D = _second_differences(self.grid / PENALTY_LENGTH_MM)

    def basis(self, s: np.ndarray, est: Estimate | None = None) -> np.ndarray:
        s = np.clip(np.asarray(s, dtype=float), self.grid[0], self.grid[-1])
        eye = np.eye(len(self.grid))
        return np.stack([np.interp(s, self.grid, eye[j]) for j in range(len(self.grid))], 1)

    def solve(self, states: list[FrameState], prev: Estimate | None) -> Estimate:
        P = len(self.grid)
        designs = [st.design(self.basis(st.system.s)) for st in states]
        A, b = stacked(states, designs)
        norms = np.linalg.norm(A, axis=0)
        informed = norms > 1e-9 * max(float(norms.max()), 1e-300)
        idx = np.flatnonzero(informed)
        c_ref = float(bounded_lsq(A[:, idx].sum(1, keepdims=True), b)[0])
        D = self.D[:, idx] / c_ref if len(idx) >= 3 else np.zeros((0, len(idx)))
        lam = self.smoothness if self.smoothness is not None else _choose_lambda(A[:, idx], b, D)
        scale = np.sqrt(np.trace(A[:, idx].T @ A[:, idx]) / max(np.trace(D.T @ D), 1e-300))
        pen = np.sqrt(lam) * scale * D
        theta = np.full(P, np.nan)
        theta[idx] = bounded_lsq(A[:, idx], b, pen if len(pen) else None)
        for j in np.flatnonzero(~informed):  # no load reaches: the nearest informed value
            theta[j] = theta[idx[np.argmin(np.abs(idx - j))]]
        full_pen = np.zeros((P, P))
        if len(pen):
            full_pen[np.ix_(idx, idx)] = pen.T @ pen
        return Estimate(theta, designs, [np.zeros((len(d), 0)) for d in designs], informed,
                        penalty=full_pen, info={"lambda": float(lam), "pen_rows": pen})

    def resolve(self, states: list[FrameState], est: Estimate) -> np.ndarray:
        """θ (P,) on other linearizations with ``est``'s penalty and informed nodes."""
        designs = [st.design(self.basis(st.system.s)) for st in states]
        A, b = stacked(states, designs)
        idx = np.flatnonzero(est.informed)
        pen = est.info["pen_rows"]
        theta = est.theta.copy()
        theta[idx] = bounded_lsq(A[:, idx], b, pen if len(pen) else None)
        return theta

    def compliance(self, s: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        B = self.basis(s)
        return B @ params, B


def _second_differences(x: np.ndarray) -> np.ndarray:
    """Rows (m−2, m) approximating ``f''`` on nodes ``x`` (m,), times √(mean spacing)."""
    m = len(x)
    D = np.zeros((max(m - 2, 0), m))
    for j in range(1, m - 1):
        h1, h2 = x[j] - x[j - 1], x[j + 1] - x[j]
        D[j - 1, j - 1:j + 2] = [2 / (h1 * (h1 + h2)), -2 / (h1 * h2), 2 / (h2 * (h1 + h2))]
    return D * np.sqrt(np.mean(np.diff(x))) if m > 2 else D


def _choose_lambda(A: np.ndarray, b: np.ndarray, D: np.ndarray) -> float:
    """The penalty weight (relative to the data's, see :meth:`TableProfile.solve`) that
    minimizes ``rss + log(N) · edf``, the weighted residual (in units of the noise) plus
    the Bayesian information criterion's price per effective parameter (``edf = tr S``).
    Generalized cross-validation, whose price is ~2 per parameter, left ±20 % wiggles in
    the tables of simulated uniform wires (the residuals' slight correlation along the
    wire looks like signal to it)."""
    if len(D) == 0:
        return 0.0
    H = A.T @ A
    g = A.T @ b
    R = D.T @ D
    scale = np.trace(H) / max(np.trace(R), 1e-300)
    price = np.log(max(len(b), 2))
    best, best_lam = np.inf, 0.0
    for lam in LAMBDAS:
        M = H + lam * scale * R
        x = np.linalg.solve(M, g)
        r = b - A @ x
        v = float(r @ r) + price * float(np.trace(np.linalg.solve(M, H)))
        if v < best:
            best, best_lam = v, float(lam)
    return best_lam
