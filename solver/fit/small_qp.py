"""Tiny dense QPs: ``min ½ xᵀ H x − gᵀ x  s.t.  G x ≤ h, A x = b``.

Used for the handful of force components of a fixed support. DAQP (an exact dual
active-set method) solves these in microseconds; Clarabel (interior point) is the
fallback when DAQP reports a failure.
"""

from __future__ import annotations

from ctypes import c_int
from dataclasses import dataclass

import daqp
import numpy as np
import qpsolvers
import scipy.sparse as sps


@dataclass
class QPSolution:
    x: np.ndarray | None
    objective: float
    status: str  # "optimal" | "failed"
    backend: str


def _objective(H: np.ndarray, g: np.ndarray, x: np.ndarray) -> float:
    return float(0.5 * x @ H @ x - g @ x)


def _daqp(H: np.ndarray, f: np.ndarray, G: np.ndarray | None, h: np.ndarray | None,
          A: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    """DAQP called as ``qpsolvers.solve_qp(..., solver="daqp")`` calls it (the same
    arrays, so the same solution), without building its ``Problem`` and ``Solution``:
    on a 4-variable QP those cost several times the solve."""
    mineq = 0 if G is None else G.shape[0]
    meq = 0 if A is None else A.shape[0]
    if mineq and meq:
        Atot = np.empty((mineq + meq, f.size))
        Atot[:mineq] = G
        Atot[mineq:] = A
        bupper = np.concatenate([h, b])
    else:
        Atot = G if mineq else A
        bupper = h if mineq else b
    return daqp_rows(H, f, Atot, bupper, mineq)


def daqp_rows(H: np.ndarray, f: np.ndarray, rows: np.ndarray, upper: np.ndarray,
              n_ineq: int) -> np.ndarray | None:
    """DAQP on ``rows x ≤ upper`` (the first ``n_ineq``) and ``rows x = upper`` (the
    rest): the solution, or None when DAQP reports a failure."""
    m = len(rows)
    sense = np.zeros(m, dtype=c_int)
    sense[n_ineq:] = 5  # equality rows
    x, _, exitflag, _ = daqp.solve(H, f, rows, upper, np.full(m, -1e30), sense,
                                   primal_start=None)
    return x if exitflag > 0 else None


@dataclass
class ScaledQP:
    """The objective ``½ xᵀ H x − gᵀ x`` prepared once for many constraint sets (the
    sides, sliding signs and normal directions tried on one support).

    Jacobi scaling x = D y: tangential columns are orders of magnitude weaker than
    normal ones, and the active-set solver is happier with a unit diagonal; H is made
    symmetric and given a tiny ridge for semidefinite cases.
    """

    H: np.ndarray
    g: np.ndarray
    D: np.ndarray
    Hs: np.ndarray
    g_s: np.ndarray

    @classmethod
    def of(cls, H: np.ndarray, g: np.ndarray) -> ScaledQP:
        n = len(g)
        diag = np.diag(H).copy()
        D = 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0))
        Hs = 0.5 * (H + H.T) * D[:, None] * D[None, :]
        Hs = Hs + np.eye(n) * 1e-12
        return cls(H, g, D, Hs, g * D)

    def solve(self, G: np.ndarray | None = None, h: np.ndarray | None = None,
              A: np.ndarray | None = None, b: np.ndarray | None = None,
              backends: tuple[str, ...] = ("daqp", "clarabel")) -> QPSolution:
        """:func:`solve_small_qp` with these constraints."""
        H, g, D = self.H, self.g, self.D
        if (G is None or len(G) == 0) and (A is None or len(A) == 0):
            x, *_ = np.linalg.lstsq(H, g, rcond=None)
            return QPSolution(x, _objective(H, g, x), "optimal", "lstsq")
        G = None if G is None or len(G) == 0 else G * D[None, :]
        h = None if G is None else h
        A = None if A is None or len(A) == 0 else A * D[None, :]
        b = None if A is None else b
        for backend in backends:
            try:
                if backend == "daqp":
                    y = _daqp(self.Hs, -self.g_s, G, h, A, b)
                else:  # interior-point backends want CSC matrices
                    P_, G_, A_ = (None if M is None else sps.csc_matrix(M)
                                  for M in (self.Hs, G, A))
                    y = qpsolvers.solve_qp(P_, -self.g_s, G_, h, A_, b, solver=backend)
            except Exception:  # a backend error means: try the next one
                y = None
            sol = self.unscaled(y, backend)
            if sol is not None:
                return sol
        return QPSolution(None, np.inf, "failed", backends[-1])

    def unscaled(self, y: np.ndarray | None, backend: str) -> QPSolution | None:
        """The solution of a scaled solve ``y`` (None: none), or None where it is not
        finite."""
        x = None if y is None else y * self.D
        if x is None or not np.all(np.isfinite(x)):
            return None
        return QPSolution(x, _objective(self.H, self.g, x), "optimal", backend)


def solve_small_qp(
    H: np.ndarray,
    g: np.ndarray,
    G: np.ndarray | None = None,
    h: np.ndarray | None = None,
    A: np.ndarray | None = None,
    b: np.ndarray | None = None,
    backends: tuple[str, ...] = ("daqp", "clarabel"),
) -> QPSolution:
    """Solve the QP (see :class:`ScaledQP`)."""
    return ScaledQP.of(H, g).solve(G, h, A, b, backends)
