"""Which end of a centerline is the free tip: the end-curvature test.

At the free distal end no moment acts, so under the model the curvature there vanishes
(for a straight rest shape): the segment up to the first contact is straight, and past a
contact right at the tip the curvature grows from zero. At the proximal end the moment of
every force acts, and the curvature generally does not vanish.

For each end, the points within ``END_MM`` of it are written in the end's frame
(chord direction ``t``, normal basis ``N``) and their normal offsets are regressed on
``[1, u, u², u³]`` (``u`` the distance along the chord, mm); the ``u²`` coefficient is
half the curvature at the end. With σ the model-free noise per coordinate, its squared
z-score summed over the d − 1 normal directions is ``χ²_end`` (χ²_{d−1} under "no
curvature at this end"). The tip is the end with the smaller ``χ²_end``.

Measured on simulated frames (0.1 mm noise) the test alone picks the right end on only
60–80 % of them: the proximal curvature is often small. So :data:`DECISIVE_CHI2` is set
high, and below it the caller says that the data cannot tell.
"""

from __future__ import annotations

import numpy as np

END_MM = 20.0
"""Length (mm) of the end segment the test looks at."""
DECISIVE_CHI2 = 25.0
"""The difference of the two ends' χ² (≈ 5 σ) above which the test decides."""


def end_curvature_chi2(points_mm: np.ndarray, s_mm: np.ndarray, sigma_mm: float,
                       end_mm: float = END_MM) -> tuple[float, float]:
    """``(χ²_first, χ²_last)`` of curvature at the first and at the last point.

    Parameters
    ----------
    points_mm : ndarray, shape (n, d)
        The measured points (mm), in their order.
    s_mm : ndarray, shape (n,)
        Arclength of each point from the first (mm).
    sigma_mm : float
        Noise per coordinate (mm).
    """
    p = np.asarray(points_mm, dtype=float)
    d = p.shape[1]
    out = []
    for u_all in (s_mm - s_mm[0], s_mm[-1] - s_mm):
        sel = np.flatnonzero(u_all <= end_mm)
        if len(sel) < 6:
            out.append(0.0)
            continue
        seg = p[sel[np.argsort(u_all[sel])]]
        chord = seg[-1] - seg[0]
        norm = float(np.linalg.norm(chord))
        if norm == 0:
            out.append(0.0)
            continue
        t = chord / norm
        basis = np.linalg.svd(np.eye(d) - np.outer(t, t))[0][:, : d - 1]
        rel = seg - seg[0]
        x = (rel @ t) / end_mm
        y = rel @ basis  # (m, d - 1) normal offsets, mm
        X = np.stack([np.ones_like(x), x, x**2, x**3], axis=1)
        xtx_inv = np.linalg.pinv(X.T @ X)
        coef = xtx_inv @ X.T @ y
        var = xtx_inv[2, 2] * max(sigma_mm, 1e-6) ** 2
        out.append(float(np.sum(coef[2] ** 2) / var))
    return out[0], out[1]
