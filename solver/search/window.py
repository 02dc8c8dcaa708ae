"""Exact searches over a window of frames: drift-bounded support paths and presence spans.

A window is W frames of one instrument solved on one candidate grid ``s_j`` (M,). Frame
``f`` gives every support ``S`` of K grid candidates a cost ``c_f(S) = rss_f(S) / σ_f²``
(its unconstrained residual in units of its own noise variance). A *path* is one support
per frame, ``S_f = (i_1, …, i_K)`` in increasing index order, in which each force moves
by at most ``r_f`` grid cells between consecutive frames (``max_drift_mm_per_frame`` over
the grid step, times the frames between them). :func:`best_path` finds the path of least
window cost ``Σ_f c_f(S_f)`` exactly, by dynamic programming (Viterbi): with the frame's
costs as a dense array over the support (M,) or (M, M), the step

    V_f(S) = c_f(S) + min_{‖S' − S‖_∞ ≤ r_f} V_{f−1}(S')

is a separable running minimum, O(M^K · r) per frame. Supports the spacing rule forbids
cost ``inf``; forces keep their order along the wire, so a path cannot swap two forces.

:func:`best_span` decides in which frames a force of the path is present: the one
contiguous run of frames maximizing ``Σ_{f ∈ run} (δ_f − κ)``, where ``δ_f`` is what the
force lowers frame f's cost by and ``κ`` the per-frame price of its magnitudes (exact:
a maximum-sum subarray).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

__all__ = ["Path", "best_path", "best_span", "running_min"]


def running_min(v: np.ndarray, reach: int, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Minimum of ``v`` over ``[i − reach, i + reach]`` along ``axis`` and its offset.

    Returns
    -------
    m : ndarray, shape of v
    offset : ndarray of int, shape of v
        ``argmin − i``, in ``[−reach, reach]``.
    """
    if reach <= 0:
        return v.copy(), np.zeros(v.shape, dtype=np.int64)
    pad = [(0, 0)] * v.ndim
    pad[axis] = (reach, reach)
    p = np.pad(v, pad, constant_values=np.inf)
    win = sliding_window_view(p, 2 * reach + 1, axis=axis)  # (..., 2r+1) on the last axis
    arg = np.argmin(win, axis=-1)
    m = np.take_along_axis(win, arg[..., None], axis=-1)[..., 0]
    return m, arg - reach


@dataclass
class Path:
    """The least-cost path of one support size over a window.

    Attributes
    ----------
    supports : ndarray of int, shape (W, K)
        Grid indices per frame, increasing along each row.
    cost : float
        ``Σ_f c_f(S_f)`` (σ² units).
    frame_costs : ndarray, shape (W,)
    """

    supports: np.ndarray
    cost: float
    frame_costs: np.ndarray


def best_path(costs: list[np.ndarray], reach: list[int]) -> Path:
    """Exact least-cost drift-bounded path (Viterbi over the window).

    Parameters
    ----------
    costs : list of W arrays, each of shape () (K = 0), (M,) or (M, M)
        Per frame, the cost of every support (``inf`` where not allowed).
    reach : list of W − 1 int
        Cells each force may move between frame f and f + 1.
    """
    W = len(costs)
    K = costs[0].ndim
    if K == 0:
        fc = np.array([float(c) for c in costs])
        return Path(np.zeros((W, 0), dtype=np.int64), float(fc.sum()), fc)
    V = costs[0].astype(float)
    back: list[list[np.ndarray]] = []
    for f in range(1, W):
        steps = []
        m = V
        for ax in range(K):
            m, off = running_min(m, reach[f - 1], ax)
            steps.append(off)
        back.append(steps)
        V = costs[f] + m
    flat = int(np.argmin(V))
    total = float(V.flat[flat])
    state = np.array(np.unravel_index(flat, V.shape))
    supports = np.zeros((W, K), dtype=np.int64)
    supports[-1] = state
    for f in range(W - 1, 0, -1):
        # undo the running minima in reverse axis order
        for ax in range(K - 1, -1, -1):
            state = state.copy()
            state[ax] += back[f - 1][ax][tuple(state)]
        supports[f - 1] = state
    fc = np.array([float(costs[f][tuple(supports[f])]) for f in range(W)])
    return Path(supports, total, fc)


def best_span(gain: np.ndarray, price: float) -> tuple[int, int, float]:
    """The contiguous run ``[a, b]`` maximizing ``Σ (gain_f − price)``.

    Returns ``(a, b, score)``; ``(-1, -1, 0.0)`` when every run scores ≤ 0 (the force
    is nowhere worth its price).
    """
    best, a_best, b_best = 0.0, -1, -1
    run, a = 0.0, 0
    for f, v in enumerate(np.asarray(gain, dtype=float) - price):
        if run <= 0.0:
            run, a = v, f
        else:
            run += v
        if run > best:
            best, a_best, b_best = run, a, f
    return a_best, b_best, float(best)
