"""How sure the calibration is: the covariance of the profile's parameters at the fixed point.

At the fixed point the estimate solves ``X̃ᵀ W (ỹ − X̃ θ) = 0`` with ``X̃ = Π X(p̂)`` built on
the model's own shape ``p̂``, which moves with the data too. A perturbation ``ε`` of the
points moves ``θ`` by ``δθ``, the anchor terms by ``δν`` and the shape by ``q = X δθ + K q
+ N δν``, where ``K = ∂(X(p) θ)/∂p`` is how the loads' moment arms and tangents follow the
shape (a rotation of the shape turns a dead load's arm). Eliminating ``δν`` (``Π``: off
the anchor terms, ``QQᵀ = 1 − Π``):

    q = (I − ΠK)⁻¹ (X̃ δθ + QQᵀε),
    A δθ = Σ_f w_f² (X̃_fᵀ − C_f Q_fᵀ) ε_f,   A = Σ_f w_f² X̃_fᵀ (X̃_f + K_f Z_f),
    C_f = X̃_fᵀ K_f (I − Π_f K_f)⁻¹ Q_f,     Z_f = (I − Π_f K_f)⁻¹ X̃_f,

so ``Var θ = s² A⁻¹ (Σ_f w_f² (X̃_fᵀX̃_f + C_f C_fᵀ) + λDᵀD) A⁻ᵀ`` for white noise of
``σ_f = 1/w_f`` (``s²`` the weighted residual's Birge ratio; ``λDᵀD`` the ``table``
penalty, as in Wahba's Bayesian interval). The plain ``σ² (X̃ᵀX̃)⁻¹`` is 1.5–1.9× too small
in standard deviation on simulated 20–77° bends. ``K`` is applied matrix-free (finite
differences of ``J²(c b)`` on the shape) and ``(I − ΠK)⁻¹`` by GMRES. Nonlinear parameters
(the soft tip's length) enter through their columns ``∂p/∂L`` as if linear.

Correlated residuals (smooth segmentation error) widen each parameter's variance by the
Newey–West (Bartlett, 20 mm) factor of its scores ``X̃_iᵀ r_i`` over their white (HC0)
variance, never narrowing it (as the force fit's ``correlation_factor``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rodforce.solver.calibrate.fit import FixedPoint
from rodforce.solver.model.count_rule import SIGMA_FLOOR_MM
from rodforce.solver.uncertainty.intervals import CORRELATION_LAG_MM

Z95 = 1.959963984540054


@dataclass
class Covariance:
    """The parameters' covariance and what went into it.

    Attributes
    ----------
    V : ndarray, shape (P + E, P + E)
        Covariance of ``est.params`` (compliances in (N·mm²)⁻¹, the tip length in mm);
        NaN rows for parameters without information.
    birge : float
        Weighted residual variance per degree of freedom (≈ 1: each frame's σ is its own).
    correlation : ndarray, shape (P + E,)
        The Newey–West factor applied to each parameter's variance (≥ 1).
    """

    V: np.ndarray
    birge: float
    correlation: np.ndarray
    V_white: np.ndarray | None = None

    def inflation(self) -> np.ndarray:
        """Per parameter, ``V / V_white`` (≥ 1): what the tip's slide and correlated
        residuals add to the white-noise variance (for the profile-likelihood sets)."""
        if self.V_white is None:
            return np.ones(len(self.V))
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.diag(self.V) / np.diag(self.V_white)
        return np.where(np.isfinite(r), np.maximum(r, 1.0), 1.0)

    def sd(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.V), 0.0))


def covariance(fp: FixedPoint, profile) -> Covariance:
    """:class:`Covariance` of ``fp.estimate`` (module docstring)."""
    est = fp.estimate
    n_par = len(est.params)
    keep = np.concatenate([est.informed, np.ones(n_par - len(est.theta), bool)])
    if len(est.theta) == 2 and not est.informed[0]:
        keep[2:] = False  # soft tip without a load on the tip: its length is unseen too
    idx = np.flatnonzero(keep)
    k = len(idx)
    A = np.zeros((k, k))
    meat_nw = np.zeros_like(A)
    meat_0 = np.zeros_like(A)
    slides = []
    rss_w, rows = 0.0, 0
    for f, (st, s) in enumerate(zip(fp.states, fp.systems, strict=True)):
        m = s.model
        Xt = m.project(np.concatenate([est.designs[f], est.extra[f]], 1)[:, idx])
        w2 = st.w**2
        A += w2 * Xt.T @ Xt
        c_nodes = profile.basis(s.s, est) @ est.theta
        slides.append((w2 * Xt.T @ m.project(s.slide_column(st.lin, c_nodes, st.bend)),
                       tip_uncertainty_mm(s)))
        r = st.y - m.project(est.designs[f]) @ est.theta
        rss_w += w2 * float(r @ r)
        rows += s.rows - s.n_nuisance
        # Scores of the residual's part normal to the wire: along it, the smoothed tip's
        # slide (counted above) and the arclength's wiggle show as smooth error too.
        t = st.lin.tangents
        rn = r.reshape(s.n, s.dim)
        rn = (rn - np.einsum("id,id->i", rn, t)[:, None] * t).reshape(-1)
        U = w2 * (Xt * rn[:, None]).reshape(s.n, s.dim, -1).sum(1)  # (n, k) scores per node
        spacing = float(np.median(np.diff(s.s)))
        meat_nw += _newey_west(U, CORRELATION_LAG_MM, spacing)
        meat_0 += U.T @ U
    B = A.copy()
    if est.penalty is not None:
        pen = est.penalty[np.ix_(idx, idx)]
        A += pen
        B += pen
    birge = rss_w / max(rows - k, 1)
    Ai = np.linalg.pinv(A)
    V = birge * Ai @ B @ Ai.T
    white = V.copy()
    for g, sd in slides:  # where along the wire the loads sit: the tip's smoothing error
        u = Ai @ g
        V += sd**2 * np.outer(u, u)
    Hi = Ai
    v_nw = np.diag(Hi @ meat_nw @ Hi.T)
    v_0 = np.diag(Hi @ meat_0 @ Hi.T)
    factor = np.where(v_0 > 0, np.maximum(v_nw / np.where(v_0 > 0, v_0, 1.0), 1.0), 1.0)
    g = np.sqrt(factor)
    V = V * g[:, None] * g[None, :]
    full = np.full((n_par, n_par), np.nan)
    full[np.ix_(idx, idx)] = V
    corr = np.ones(n_par)
    corr[idx] = factor
    full_white = np.full((n_par, n_par), np.nan)
    full_white[np.ix_(idx, idx)] = white
    return Covariance(full, float(birge), corr, full_white)


def tip_uncertainty_mm(system) -> float:
    """Standard deviation (mm) of the loads' positions along the frame: the smoothed tip's
    (:func:`rodforce.solver.calibrate.frames.tip_factor`) for the noise seen in the points
    (at least the resolution floor)."""
    return system.tip_factor * max(float(system.cl.noise_sigma_mm), SIGMA_FLOOR_MM)


def _newey_west(U: np.ndarray, lag_mm: float, spacing_mm: float) -> np.ndarray:
    """``Σ_{|h|≤L} (1 − |h|/(L+1)) Σ_i u_i u_{i+h}ᵀ`` of node scores ``U`` (n, k)."""
    n = len(U)
    lag = int(min(max(round(lag_mm / max(spacing_mm, 1e-9)), 1), n - 1))
    meat = U.T @ U
    for h in range(1, lag + 1):
        c = U[h:].T @ U[:-h]
        meat += (1.0 - h / (lag + 1)) * (c + c.T)
    return meat


def compliance_interval(c: np.ndarray, grad: np.ndarray, cov: Covariance
                        ) -> tuple[np.ndarray, np.ndarray]:
    """95 % interval ``[lo, hi]`` of the compliance at rows with value ``c`` (m,) and
    gradient ``grad`` (m, P + E) in the parameters; NaN where a parameter it depends on
    has no information."""
    V = cov.V
    used = np.abs(grad) > 0
    bad = np.any(used & ~np.isfinite(np.diag(V))[None, :], axis=1)
    Vz = np.where(np.isfinite(V), V, 0.0)
    sd = np.sqrt(np.maximum(np.einsum("mi,ij,mj->m", grad, Vz, grad), 0.0))
    lo, hi = c - Z95 * sd, c + Z95 * sd
    lo[bad], hi[bad] = np.nan, np.nan
    return lo, hi
