"""95 % intervals for estimated contact positions (``s_ci95_range_mm``).

A strong force's position is pinned to a fraction of a millimetre, a weak one's may be
uncertain by centimetres. The interval is a profile-likelihood one, like the magnitude
intervals (:mod:`rodforce.solver.uncertainty.intervals`) and on the same linearization: the shape is
linearized in a shift of every contact around the fit (``p ≈ A F + J δs``), and the
interval of ``s_k`` is the range of ``ŝ_k + δs_k`` over

    {(F_k, δs_k) : profiled residual ≤ its minimum + q_k + χ²₁(0.95) σ²}
    ∩ {F_k in its friction cone and sliding rule},

every other force and shift and the anchor profiled out (``q_k``, the constrained
estimate's excess, keeps the set non-empty). The friction cone matters: left out, a
force's nearly unobservable tangential part trades against its position and the
intervals of strong forces came out ~5× wider than their errors.

The magnitude intervals of these methods come from the same set (the range of
``|F_k|`` over it).

What it does not see: a second, distant minimum of the residual along ``s`` (a weak
force fitted to the noise at another place). A scan of each contact over a 1 mm grid
for such minima was tried: it raised the coverage by one point (90.9 → 92.0 % of 176
forces in five families at 0.1 mm) for 7 ms (2D) to 15 ms (3D) a frame, so it is not
done. The calibration is measured by ``tests/solver/test_global.py`` and printed by
``benchmarks/accuracy.py``. A force that was not found has no interval.
"""

from __future__ import annotations

import numpy as np

from rodforce.solver.uncertainty.extremes import checked_interval
from rodforce.solver.uncertainty.intervals import free_estimate, magnitude_range, profile_set


def profiled_intervals(
    s_hat: np.ndarray,
    H: np.ndarray,
    g: np.ndarray,
    x_hat: np.ndarray,
    sigma2: float,
    rows_for: list[tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]],
    search: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """95 % intervals of each estimated force's magnitude (K, 2) mN and arclength (K, 2)
    mm, ``[lo, hi]``, over the same profile set of ``(F_k, δs_k)``.

    The magnitude interval is the range of ``|F_k|`` over that set
    (:func:`rodforce.solver.uncertainty.intervals.magnitude_range`), as
    :func:`rodforce.solver.uncertainty.intervals.magnitude_intervals` with the positions
    profiled out.

    Parameters
    ----------
    s_hat : ndarray, shape (K,)
        Estimated contact arclengths (mm).
    H, g : ndarray, shapes (K*d + K, K*d + K) and (K*d + K,)
        Normal equations of the forces (mN) and the position shifts (mm),
        :func:`rodforce.solver.uncertainty.intervals.position_augmented`.
    x_hat : ndarray, shape (K*d,)
        Constrained force estimate (mN).
    sigma2 : float
        Residual noise variance (mm²).
    rows_for : per force, (G, h, A, b) of its own constraints on its (d,) block.
    search : (lo, hi)
        Search range (mm); the position intervals are clipped to it.
    """
    s_hat = np.asarray(s_hat, dtype=float)
    K = len(s_hat)
    if K == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    d = len(x_hat) // K
    Hinv, x_free = free_estimate(H, g)
    mag = np.linalg.norm(x_hat.reshape(K, d), axis=1)
    mags = np.repeat(mag[:, None], 2, axis=1)
    pos = np.repeat(s_hat[:, None], 2, axis=1)
    for k in range(K):
        idx = np.r_[k * d:(k + 1) * d, K * d + k]
        f_hat = x_hat[k * d:(k + 1) * d]
        c_hat = f_hat / mag[k] if mag[k] > 0 else np.eye(d)[0]
        G, h, A, b = rows_for[k]
        G, A = _lift(G, d), None if A is None else _lift(A, d)
        S, center, r2, P = profile_set(Hinv, x_free, idx, np.r_[f_hat, 0.0], sigma2)
        # The shift's range is solved in the magnitude's first batch (the same numbers
        # as alone); only where its closed form fails does checked_interval take over.
        m_lo, m_hi, shift = magnitude_range(S, center, r2, c_hat, G, h, A, b, P=P, extra=1,
                                            inside=np.r_[f_hat, 0.0], also=np.eye(d + 1)[d:])
        mags[k] = m_lo, m_hi
        lo, hi = shift[0]
        if not (np.isfinite(lo) and np.isfinite(hi)):
            lo, hi = checked_interval(S, center, r2, np.eye(d + 1)[d], G, h, A, b, P=P)
        pos[k] = s_hat[k] + lo, s_hat[k] + hi
    return mags, np.clip(pos, float(search[0]), float(search[1]))


def _lift(rows: np.ndarray, d: int) -> np.ndarray:
    """Rows on a force block (r, d) as rows on [force, shift] (r, d + 1)."""
    rows = np.asarray(rows, float).reshape(-1, d)
    return np.hstack([rows, np.zeros((len(rows), 1))])
