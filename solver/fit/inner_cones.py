"""The QPs of one support under inner friction cones whose normal directions change.

A fixed support's forces are fitted under ``|t_k·F_k| ≤ μ u_k·F_k`` for chosen unit
normal directions ``u_k`` (both sides in 2D, iterated in 3D; see
:mod:`rodforce.constraints.friction`) and one sign's sliding rows. Only the friction
rows depend on ``u``: the objective's scaling (:class:`~rodforce.solver.fit.small_qp.
ScaledQP`), the sliding and equality rows, their scaled copies and the right-hand sides
are prepared once per support and sign. DAQP receives the arrays ``ScaledQP.solve``
would build, so the solutions are the same to the bit; where DAQP fails, the same
fallback (Clarabel through qpsolvers) runs.

Why: the 3D polish and final fit iterate the directions ~200 times a frame, and the
rows' assembly cost more than DAQP's solve.
"""

from __future__ import annotations

import numpy as np

from rodforce.constraints.friction import FrictionCone, block_rows
from rodforce.solver.fit.small_qp import QPSolution, ScaledQP, daqp_rows


class InnerCones:
    """:meth:`solve` for normal directions ``U`` (K, d): the QP's solution and its
    (unscaled) inequality rows ``G x ≤ h``.

    Parameters
    ----------
    qp : the support's objective, prepared
    tangents : (K, d) unit tangents at the contacts
    friction : the cone (``mu`` None: no friction rows, the generic path)
    sliding_rows : (G, h, A, b) of the sliding rule for one sign
    """

    def __init__(self, qp: ScaledQP, tangents: np.ndarray, friction: FrictionCone,
                 sliding_rows: tuple) -> None:
        self.qp, self.tangents, self.friction = qp, tangents, friction
        self.Gs, self.hs, self.A, self.b = sliding_rows
        self.solves = 0

    def _prepare(self) -> None:
        qp, tangents = self.qp, self.tangents
        K = len(tangents)
        self.T = block_rows(tangents)
        D = qp.D[None, :]
        self.h = np.concatenate([np.zeros(2 * K), self.hs])
        self.Gs_scaled = self.Gs * D
        has_eq = self.A is not None and len(self.A) > 0
        self.A_scaled = self.A * D if has_eq else None
        self.bupper = np.concatenate([self.h, self.b]) if has_eq else self.h
        self.m_in = 2 * K + len(self.Gs)
        self.f = -qp.g_s

    def solve(self, U: np.ndarray) -> tuple[QPSolution, np.ndarray, np.ndarray]:
        friction = self.friction
        self.solves += 1
        if friction.mu is None or self.solves == 1:
            # The first solve (often the only one: a fit's later passes keep their
            # pattern) takes the plain path; preparing pays from the second on.
            Gf, hf = friction.linear_rows(self.tangents, U)
            G, h = np.vstack([Gf, self.Gs]), np.concatenate([hf, self.hs])
            return self.qp.solve(G, h, self.A, self.b), G, h
        if self.solves == 2:
            self._prepare()
        Ub = block_rows(U)
        Gf = np.vstack([self.T - friction.mu * Ub, -self.T - friction.mu * Ub])
        G = np.vstack([Gf, self.Gs])
        qp = self.qp
        parts = [Gf * qp.D[None, :], self.Gs_scaled]
        if self.A_scaled is not None:
            parts.append(self.A_scaled)
        try:
            y = daqp_rows(qp.Hs, self.f, np.vstack(parts), self.bupper.copy(), self.m_in)
        except Exception:  # as ScaledQP.solve: a backend error means the next one
            y = None
        sol = qp.unscaled(y, "daqp")
        if sol is None:
            sol = qp.solve(G, self.h, self.A, self.b, backends=("clarabel",))
        return sol, G, self.h
