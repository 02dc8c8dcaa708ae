"""The design of a whole candidate grid in O(n·d³ + n·M·d²), equal to ``RodModel.design``.

``RodModel.design`` builds ``B`` (n, M, d, d) and integrates it twice along s for every
candidate. The same result follows from a few integrals that do not depend on the
candidate, because

- ``B_ik = λ_ik (G_0(i) + Σ_c p̃_k[c] G_c(i))`` is affine in the contact point p̃_k with
  node functions ``G_c`` (``G_c = (e_c tᵢᵀ − t_i[c] I)/EI_i``,
  ``G_0 = −(p_i tᵢᵀ − (tᵢ·p_i) I)/EI_i``), and
- the step ``λ_ik = [s_i > s̃_k] = [i ≥ m_k]`` only truncates the trapezoidal sums: with
  ``F1 = cumtrapz(f)``, ``F2 = cumtrapz(F1)`` and ``β = ½ Δs_{m−1}``,
  ``cumtrapz(λ f)_i = [i ≥ m](F1_i − q)`` and
  ``cumtrapz(cumtrapz(λ f))_i = [i ≥ m](F2_i − s_i q + r)``,
  ``q = F1_m − β f_m``, ``r = β² f_m − F2_m + s_m q``.

This is the same trapezoidal rule term by term (only the rounding differs); the tests
compare it with ``RodModel.design``. It is what makes a 1 mm grid over 140 mm cheap
enough for the 20 ms budget of ``global``.
"""

from __future__ import annotations

import numpy as np

from rodforce.solver.model.grid import GridSystem
from rodforce.solver.model.rod import Linearization, RodModel, cumtrapz0


def grid_design(model: RodModel, lin: Linearization, s_mm: np.ndarray) -> np.ndarray:
    """``A`` (n*d, M*d) for contacts at ``s_mm`` (M,) on ``lin``, as ``model.design``."""
    s_mm = np.asarray(s_mm, dtype=float)
    s, n, d, M = model.s, model.n, model.dim, len(s_mm)
    t, p = lin.tangents, lin.points
    w = model.inv_ei
    eye = np.eye(d)
    # Node functions G (n, d, d, d + 1): index 0 is G_0, index 1 + c is G_c.
    G = np.empty((n, d, d, d + 1))
    G[..., 0] = -(p[:, :, None] * t[:, None, :] - np.einsum("id,id->i", t, p)[:, None, None]
                  * eye) * w[:, None, None]
    for c in range(d):
        Gc = -t[:, c, None, None] * eye
        Gc[:, c, :] += t
        G[..., 1 + c] = Gc * w[:, None, None]
    F1 = cumtrapz0(G, s)
    F2 = cumtrapz0(F1, s)
    coef = np.concatenate([np.ones((M, 1)), model.points_at(lin, s_mm)], 1)  # (M, d + 1)
    m = np.searchsorted(s, s_mm, side="right")  # first node proximal to each contact
    mc = np.minimum(m, n - 1)
    beta = np.where((m >= 1) & (m < n), 0.5 * (s[mc] - s[np.maximum(mc - 1, 0)]), 0.0)
    fm = np.einsum("kabc,kc->kab", G[mc], coef)  # f_k at node m_k, (M, d, d)
    F1m = np.einsum("kabc,kc->kab", F1[mc], coef)
    F2m = np.einsum("kabc,kc->kab", F2[mc], coef)
    q = F1m - beta[:, None, None] * fm
    r = (beta**2)[:, None, None] * fm - F2m + s[mc][:, None, None] * q
    live = m < n  # a contact beyond the last node bends nothing
    q[~live] = 0.0
    r[~live] = 0.0
    a = model.a
    mask = (np.arange(n)[:, None] >= m[None, :]) & live[None, :]  # (n, M)
    c1a = (np.einsum("abc,kc->kab", F1[a], coef) - q) * mask[a][:, None, None]  # (M, d, d)
    ds = s - s[a]
    # One (n, M) block per entry (i, j) of the d×d kernel: the truncated double integral
    # F2·coef − s q + r is a single product [F2_ij | −s | 1] @ [coefᵀ; q_ij; r_ij], then
    # masked and referred to the anchor. Blockwise, each pass touches n·M numbers and the
    # result is written once in its final layout (a 1.6× faster assembly than whole
    # (n, d, d, M) arrays plus a transposed copy).
    out = np.empty((n, d, M, d))
    lhs = np.empty((n, d + 3))
    lhs[:, d + 1] = -s
    lhs[:, d + 2] = 1.0
    rhs = np.empty((d + 3, M))
    rhs[: d + 1] = coef.T
    for i in range(d):
        for j in range(d):
            lhs[:, : d + 1] = F2[:, i, j, :]
            rhs[d + 1] = q[:, i, j]
            rhs[d + 2] = r[:, i, j]
            X = lhs @ rhs
            X *= mask
            X -= X[a]
            X -= np.outer(ds, c1a[:, i, j])
            out[:, i, :, j] = X
    return out.reshape(n * d, M * d)


def build_grid_system(
    model: RodModel, s_mm: np.ndarray, lin: Linearization | None = None
) -> GridSystem:
    """:meth:`rodforce.solver.model.grid.GridSystem.build` with :func:`grid_design` for the
    design."""
    lin = lin or model.first_linearization()
    s_mm = np.asarray(s_mm, dtype=float)
    Ar = model.whiten(grid_design(model, lin, s_mm))
    Ar -= model.Q @ (model.Q.T @ Ar)  # model.project, in place: Ar is ~2.4 MB
    yr = model.project(model.y - model.offset(lin))
    H = Ar.T @ Ar
    g = Ar.T @ yr
    d = model.dim
    diag = np.diag(H).reshape(-1, d).sum(1) / d
    return GridSystem(
        s_mm=s_mm, dim=d, H=H, g=g, yy=float(yr @ yr),
        tangents=model.tangents_at(lin, s_mm), scale=np.sqrt(np.maximum(diag, 1e-300)),
        n_rows=model.n * d, n_free=model.n_anchor_params,
    )
