"""How sure the calibration is: the covariance of the profile's parameters at the fixed point.

Three parts, each measured against repeated noise draws on simulated wires:

- **the least-squares covariance** ``V = s² A⁻¹``, ``A = Σ_f X̃_fᵀX̃_f/σ_f² (+ λDᵀD)``
  (``X̃_f = Π_f X_f`` off the anchor terms; the soft tip's length enters through its column
  ``∂p/∂L`` as a third parameter; for a table Wahba's Bayesian form with the penalty), ``s²``
  the weighted residual's Birge ratio;
- **where along the wire the loads sit**: arclength is counted from the smoothed curve's
  first point, which the Savitzky–Golay end fit misplaces along the wire by
  ``tip_factor · σ`` (0.07–0.09 mm at 0.1 mm noise; :func:`.frames.tip_factor`), sliding
  every load of the frame against the nodes; ``V += Σ_f sd_f² u_f u_fᵀ`` with
  ``u_f = A⁻¹ X̃_fᵀ (∂p/∂δ)/σ_f²`` the estimate's response to that slide. On a 3-frame
  uniform wire (40 draws) the standard deviation predicted was 0.108 %, observed 0.106 %;
  without the slide 0.05 %;
- **correlated residuals** (smooth segmentation error) widen each parameter's variance by
  the Newey–West (Bartlett, 20 mm) factor of its scores on the residual's part normal to the
  wire over their white (HC0) variance, never narrowing it (as the force fit's
  ``correlation_factor``).

- **the fixed point's own response**: one re-linearization maps the parameters ``θ`` to
  ``θ' = T(θ, y)``; at the fixed point ``dθ = (I − R)⁻¹ (∂T/∂y) dy`` with ``R = ∂T/∂θ``,
  and the noise moves ``T`` not only through the solve (the terms above) but through the
  shape the next solve is built on, chiefly by turning it against the dead loads (the part
  the anchor terms absorb, ``Q_fᵀ y_f``: ``V += s² Σ_f σ_f² D_f D_fᵀ``,
  ``D_f = ∂T/∂(Q_fᵀ y_f)``). ``R`` and ``D_f`` are taken by finite differences of the
  iteration itself (:func:`iteration_jacobians`); ``(I − R)⁻¹``'s eigenvalues are capped
  at a response of 20×. On simulated wires ``R`` was −0.15 to 0.1: a few per cent either
  way. Not counted: the noise that reaches the next linearization through the smoothed
  residual (:func:`rodforce.solver.calibrate.fit.linearization_target`); on a wire with two
  opposed loads the intervals came out 1.5× wider than the scatter of 20 draws (0.090 %
  against 0.058 %), on the 3-frame wire above they matched (0.108 % against 0.106 %).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rodforce.solver.calibrate.fit import FixedPoint, linearization_target
from rodforce.solver.calibrate.profiles import FrameState
from rodforce.solver.model.count_rule import SIGMA_FLOOR_MM
from rodforce.solver.uncertainty.intervals import CORRELATION_LAG_MM

Z95 = 1.959963984540054
FD_RELATIVE = 1e-4
"""Relative step of the parameters' finite differences."""
FD_STEP_MM = 1e-3
"""Largest node displacement of the shapes' finite-difference steps (mm)."""
MAX_RATE = 0.95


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
    rate: float = 0.0
    """The re-linearization's contraction rate at the fixed point (largest |eigenvalue| of
    ``R``); near 1 the estimate follows the noise far more than one solve does."""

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
    R, D = iteration_jacobians(fp, profile)
    R, D = R[np.ix_(idx, idx)], [d[idx] for d in D]
    for d, st in zip(D, fp.states, strict=True):  # the noise that moves the anchor terms
        V += birge * np.outer(d, d) if d.ndim == 1 else birge * (d @ d.T) / st.w**2
    for g, sd in slides:  # where along the wire the loads sit: the tip's smoothing error
        u = Ai @ g
        V += sd**2 * np.outer(u, u)
    M, rate = _feedback(R)
    V = M @ V @ M.T
    white = birge * M @ Ai @ B @ Ai.T @ M.T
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
    return Covariance(full, float(birge), corr, full_white, rate)


def iteration_jacobians(fp: FixedPoint, profile) -> tuple[np.ndarray, list[np.ndarray]]:
    """How one re-linearization moves the parameters at the fixed point.

    Returns ``R`` (n_par, n_par), ``∂θ'/∂θ`` (rows and columns of nonlinear parameters,
    the soft tip's length, zero: it is searched outside the fixed point), and per frame
    ``D_f`` (n_par, q_f), ``∂θ'/∂(Q_fᵀ y_f)``: how the part of the noise the anchor terms
    absorb moves the parameters by moving the shape the next solve is built on (it turns
    the shape against the dead loads). By forward differences of the iteration itself
    (model shapes, arclength rescaled, re-linearized, solved again with everything else
    held), on the shapes the iteration linearizes on (:func:`.fit.linearization_target`).
    """
    est = fp.estimate
    theta = est.theta
    n_par, P = len(est.params), len(theta)

    def solved(targets) -> np.ndarray:
        states = []
        for s, st, p in zip(fp.systems, fp.states, targets, strict=True):
            s2 = s.with_arclength(p)
            lin = s2.model.relinearize(p)
            y, off = s2.data(lin)
            states.append(FrameState(s2, lin, s2.bending(lin), y, off, st.w))
        return profile.resolve(states, est)

    base = [linearization_target(s, p) for s, p in zip(fp.systems, fp.fitted, strict=True)]
    ref = solved(base)
    R = np.zeros((n_par, n_par))
    for j in range(P):
        if not est.informed[j]:
            continue
        h = FD_RELATIVE * max(abs(theta[j]), 1e-12)
        th = theta.copy()
        th[j] += h
        targets = [linearization_target(s, s.predict(X, th, st.off)) for s, X, st in
                   zip(fp.systems, est.designs, fp.states, strict=True)]
        R[:P, j] = (solved(targets) - ref) / h
    D = []
    for f, s in enumerate(fp.systems):
        Q = s.model.Q
        d = np.zeros((n_par, Q.shape[1]))
        for j in range(Q.shape[1]):
            # the data move along Q_j: the anchor terms follow, the fitted shape and its
            # target move by as much, the projected data not at all
            h = FD_STEP_MM / max(float(np.abs(Q[:, j]).max()), 1e-300)
            targets = list(base)
            targets[f] = targets[f] + h * Q[:, j].reshape(s.n, s.dim)
            d[:P, j] = (solved(targets) - ref) / h
        D.append(d)
    R[~np.isfinite(R)] = 0.0
    return R, D


def _feedback(R: np.ndarray) -> tuple[np.ndarray, float]:
    """``(I − R)⁻¹`` (the fixed point's response to what moves one solve) and the
    contraction rate; eigenvalues are capped at :data:`MAX_RATE` (a response of 20×)."""
    if R.size == 0:
        return np.eye(len(R)), 0.0
    lam, vec = np.linalg.eig(R)
    rate = float(np.max(np.abs(lam)))
    capped = np.where(lam.real > MAX_RATE, MAX_RATE + 1j * lam.imag, lam)
    try:
        M = (vec @ np.diag(1.0 / (1.0 - capped)) @ np.linalg.inv(vec)).real
    except np.linalg.LinAlgError:
        M = np.linalg.pinv(np.eye(len(R)) - R)
    return M, rate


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
