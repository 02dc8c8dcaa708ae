"""The mixed-integer formulation of ``global``, solved by SCIP via CVXPY.

An independent second certificate for the exact support search
(:mod:`rodforce.solver.methods.global_search`): same objective, same constraints, stated with
binaries
and handed to a general mixed-integer solver. In 2D, per candidate j (local parts
``a_j = F_j·t_j`` tangential, ``b_j = F_j·n_j`` normal):

- objective: ``rss = ‖R x − c‖² + const`` with ``x = Σ_j a_j t_j + b_j n_j`` and
  ``Rᵀ R = H`` (eigen-factor of the grid Gram, eigenvalues below 1e-12 of the largest
  dropped; :func:`rodforce.solver.model.low_rank.whitened`), i.e. the grid residual of
  :class:`rodforce.solver.model.grid.GridSystem`;
- activity ``z_j ∈ {0, 1}``: ``|b_j| ≤ M z_j`` (and ``|a_j| ≤ μ M z_j``, implied);
- side of contact ``w_j ∈ {0, 1}`` (the bowtie's two cones): ``w_j = 1`` means
  ``b_j ≥ 0, |a_j| ≤ μ b_j``; ``w_j = 0`` means ``b_j ≤ 0, |a_j| ≤ −μ b_j`` (big-M rows);
- sliding: a known sign is linear; an unknown common sign is one more binary;
- counts ``k_min ≤ Σ z ≤ k_max`` and spacing windows ``Σ_window z ≤ 1`` from the
  constraint objects (:mod:`constraints`); a force bound as a second-order cone.

Big-M: every optimum is at least as good as x = 0, so ``‖A x‖ ≤ 2 √yy``; friction
bounds the tangential parts by the normal ones, which turns this into a bound on the
normal parts of every feasible support (:func:`big_m`). M is the largest over the
feasible supports — a valid bound, not a tuned one — or the force bound when smaller.
Variables are scaled by their big-M (``ã = a / M_j``) so that every big-M row has
coefficients of order one: unscaled, SCIP declared wrong supports optimal. 2D only:
the 3D friction set has no finite binary description.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np

from rodforce.constraints import ConstraintSet
from rodforce.errors import InputError
from rodforce.solver.fit.batch_qp import local_frames
from rodforce.solver.model.grid import GridSystem
from rodforce.solver.model.low_rank import whitened

SCIP_PARAMS = {"separating/maxrounds": 1, "separating/maxroundsroot": 5}
"""Fewer cutting-plane rounds: on these small dense problems SCIP's separation of the
quadratic objective dominates its run time (measured: 2–4× faster, same optima)."""


@dataclass
class MIQPResult:
    """Best support found by SCIP for one number of forces, and SCIP's certificate."""

    support: np.ndarray  # (K,) candidate indices
    x: np.ndarray  # (M*d,) stacked forces on the grid, mN
    rss: float  # mm², of the returned forces (evaluated on the grid system)
    lower_bound: float  # mm², SCIP's dual bound
    status: str  # "optimal" | "time_limit" | ...
    nodes: int
    time_ms: float
    big_m_mN: float

    @property
    def gap(self) -> float:
        return max(self.rss - self.lower_bound, 0.0)

    def certificate(self) -> dict:
        return {
            "forces": int(len(self.support)), "best_rss_mm2": float(self.rss),
            "lower_bound_mm2": float(self.lower_bound), "gap_mm2": float(self.gap),
            "status": self.status, "nodes": int(self.nodes), "time_ms": float(self.time_ms),
            "big_m_mN": float(self.big_m_mN),
        }


def _feasible_supports(s: np.ndarray, cs: ConstraintSet, K: int) -> np.ndarray:
    ok = [c for c in itertools.combinations(range(len(s)), K)
          if cs.spacing.feasible_support(s[list(c)])]
    return np.array(ok, dtype=int).reshape(-1, K)


NU_GRID = (0.0, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)
"""Multipliers (relative to the median normal diagonal) tried by :func:`big_m`."""


def big_m(gs: GridSystem, cs: ConstraintSet, sizes: list[int]) -> np.ndarray:
    """Valid bounds (M,) mN on each candidate's normal part at any optimum.

    For a support S with local parts ``(a, b)``, friction gives ``‖a‖² ≤ μ² ‖b‖²``, so
    ``xᵀ H x ≥ β_S ‖b‖²`` with ``β_S = max_ν λmin(H_bb − H_ba (H_aa + ν I)⁻¹ H_ab) − ν μ²``
    (weak duality, any ν ≥ 0); with ``xᵀ H x ≤ 4 yy`` at any optimum,
    ``|b_k| ≤ 2 √(yy / β_S)``. Candidate j gets the largest over the feasible supports
    that contain it (capped by the force bound).
    """
    mu = cs.friction.mu or 0.0
    fr = local_frames(gs.tangents)
    d = gs.dim
    H4 = np.einsum("iap,iajb,jbq->ipjq", fr, gs.H.reshape(gs.M, d, gs.M, d), fr)
    scale = float(np.median(np.einsum("ipip->ip", H4)[:, 1]))
    worst = np.zeros(gs.M)
    for K in sizes:
        sup = _feasible_supports(gs.s_mm, cs, K)
        if len(sup) == 0:
            continue
        blk = H4[sup[:, :, None], :, sup[:, None, :], :]  # (S, K, K, d, d): [k, l, p, q]
        Hbb, Hab, Haa = blk[..., 1, 1], blk[..., 0, 1], blk[..., 0, 0]
        beta = np.full(len(sup), -np.inf)
        for nu in NU_GRID if mu > 0 and cs.sliding.sliding != "none" else (np.inf,):
            if np.isinf(nu):  # tangential parts are zero: the normal block alone
                val = np.linalg.eigvalsh(Hbb)[:, 0]
            else:
                reg = Haa + nu * scale * np.eye(K)
                S = Hbb - np.swapaxes(Hab, 1, 2) @ np.linalg.solve(reg, Hab)
                val = np.linalg.eigvalsh(S)[:, 0] - nu * scale * mu * mu
            beta = np.maximum(beta, val)
        bound = np.where(beta > 0, 2.0 * np.sqrt(gs.yy / np.maximum(beta, 1e-300)), np.inf)
        np.maximum.at(worst, sup.ravel(), np.repeat(bound, K))
    if not np.all(np.isfinite(worst)):
        raise InputError("contacts", "no finite big-M for the mixed-integer path on this grid "
                         "(the friction-free fit is unbounded)")
    return worst


def solve_miqp(
    gs: GridSystem, cs: ConstraintSet, K: int, time_limit_s: float | None = None,
    big_m_mN: np.ndarray | None = None, fix: np.ndarray | None = None,
    scip_params: dict | None = None,
) -> MIQPResult | None:
    """Best support of exactly K forces on ``gs`` by SCIP; None when infeasible.

    ``time_limit_s`` is SCIP's limit; ``fix`` forces candidates into the support (a
    check that a given support is feasible and what it costs); ``scip_params`` are
    passed to SCIP (default :data:`SCIP_PARAMS` when called from ``global``).

    Raises
    ------
    ValueError
        ``centerline.points`` for 3D input, ``friction.coefficient`` when neither a
        friction bound nor sliding "none" bounds the tangential parts.
    """
    import cvxpy as cp

    if gs.dim != 2:
        raise InputError("centerline.points", "the mixed-integer path (solver 'scip') is 2D only")
    mu, sliding = cs.friction.mu, cs.sliding.sliding
    if mu is None and sliding != "none":
        raise InputError("friction.coefficient", "the mixed-integer path needs a friction bound")
    t0 = time.perf_counter()
    M, d = gs.M, gs.dim
    Mb = big_m(gs, cs, [K]) if big_m_mN is None else big_m_mN
    R, c = whitened(gs.H, gs.g)
    const = gs.yy - float(c @ c)
    fr = local_frames(gs.tangents)
    Pt = np.zeros((M * d, M))
    Pn = np.zeros((M * d, M))
    for j in range(M):
        Pt[j * d : (j + 1) * d, j] = fr[j, :, 0]
        Pn[j * d : (j + 1) * d, j] = fr[j, :, 1]
    # Scaled parts ã = a / M_j, b̃ = b / M_j: every big-M row has coefficients of order 1.
    a, b = cp.Variable(M), cp.Variable(M)
    z, w = cp.Variable(M, boolean=True), cp.Variable(M, boolean=True)
    cons = [cp.abs(b) <= z, cp.sum(z) == K]
    if fix is not None:
        cons += [z[int(j)] == 1 for j in fix]
    cons += cs.spacing.cvxpy(z, gs.s_mm)
    m = mu or 0.0
    if mu == 0 or sliding == "none":
        cons.append(a == 0)
    else:
        cons += [cp.abs(a) <= m * z,
                 a - m * b <= 2 * m * (1 - w), -a - m * b <= 2 * m * (1 - w), -b <= 1 - w,
                 a + m * b <= 2 * m * w, -a + m * b <= 2 * m * w, b <= w]
        if sliding == "inserting":
            cons.append(a >= 0)
        elif sliding == "retracting":
            cons.append(a <= 0)
        else:
            zeta = cp.Variable(boolean=True)
            cons += [a >= -m * zeta, a <= m * (1 - zeta)]
    Rt, Rn = R @ Pt * Mb[None, :], R @ Pn * Mb[None, :]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(Rt @ a + Rn @ b - c)), cons)
    params = {} if time_limit_s is None else {"limits/time": max(float(time_limit_s), 0.1)}
    params.update(scip_params or {})
    prob.solve(solver=cp.SCIP, scip_params=params)
    model = prob.solver_stats.extra_stats["model"]
    if a.value is None:
        return None
    x = Pt @ (Mb * a.value) + Pn @ (Mb * b.value)
    support = np.sort(np.argsort(-np.asarray(z.value))[:K])
    # Clean the incumbent: forces outside the support are numerically zero.
    mask = np.zeros(M, dtype=bool)
    mask[support] = True
    x = (x.reshape(M, d) * mask[:, None]).reshape(-1)
    rss = float(x @ gs.H @ x - 2.0 * gs.g @ x + gs.yy)
    status = {"optimal": "optimal", "timelimit": "time_limit"}.get(model.getStatus(),
                                                                   model.getStatus())
    return MIQPResult(support, x, rss, float(model.getDualbound()) + const, status,
                      int(model.getNNodes()), (time.perf_counter() - t0) * 1e3,
                      float(np.max(Mb)))
