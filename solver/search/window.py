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

__all__ = ["Path", "best_path", "best_span", "running_min"]


def running_min(v: np.ndarray, reach: int, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Minimum of ``v`` over ``[i − reach, i + reach]`` along ``axis`` and its offset.

    Returns
    -------
    m : ndarray, shape of v
    offset : ndarray of int, shape of v
        ``argmin − i``, in ``[−reach, reach]`` (the nearest on ties).
    """
    m = np.array(v, dtype=float)
    off = np.zeros(m.shape, dtype=np.int64)
    n = m.shape[axis]
    for o in range(1, min(reach, n - 1) + 1):
        for sign in (1, -1):
            # m[i] vs v[i + sign*o], where it exists
            dst = [slice(None)] * m.ndim
            src = [slice(None)] * m.ndim
            dst[axis] = slice(0, n - o) if sign > 0 else slice(o, n)
            src[axis] = slice(o, n) if sign > 0 else slice(0, n - o)
            dst_t, src_t = tuple(dst), tuple(src)
            better = v[src_t] < m[dst_t]
            m[dst_t] = np.where(better, v[src_t], m[dst_t])
            off[dst_t] = np.where(better, sign * o, off[dst_t])
    return m, off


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


@dataclass
class TrackPath:
    """The least-cost joint path of up to two forces that may appear and vanish.

    Attributes
    ----------
    supports : list of W tuples of int
        Grid indices present in each frame, increasing.
    labels : list of W tuples of int
        The identity of each present force (same label = same contact across frames).
    cost : float
        Window cost including the births' and the frames' prices (σ² units).
    """

    supports: list[tuple[int, ...]]
    labels: list[tuple[int, ...]]
    cost: float


def best_track_path(c0: list[float], c1: list[np.ndarray], c2: list[np.ndarray],
                    reach: list[int], kappa: float, tau: float, k_min: int = 0,
                    k_max: int = 2) -> TrackPath:
    """Exact least-cost path over frames of 0, 1 or 2 forces with births and deaths.

    A frame in state "no force", "one force at j" or "two forces at (i, j)" costs
    ``c0``, ``c1[j] + κ`` or ``c2[i, j] + 2κ``; a force that exists in consecutive
    frames moves by at most ``reach`` cells; a force appearing (in the first frame or
    later) costs ``τ``; vanishing is free. Viterbi over the three state families,
    O(M² r) per frame.

    Parameters
    ----------
    c0 : list of W float; c1 : list of W (M,) arrays; c2 : list of W (M, M) arrays
        Per frame costs (σ² units), ``inf`` where not allowed (``c2`` only for i < j).
    reach : list of W − 1 int
    kappa, tau : float
        Price per force per frame, and per appearance.
    k_min, k_max : int
        Forces allowed in every frame.
    """
    W = len(c0)
    M = len(c1[0])
    inf = np.inf
    ok0, ok1, ok2 = k_min <= 0, k_min <= 1 <= k_max, k_max >= 2
    cols = np.arange(M)

    def frame(n):
        a = c0[n] if ok0 else inf
        b = c1[n] + kappa if ok1 else np.full(M, inf)
        c = c2[n] + 2 * kappa if ok2 else np.full((M, M), inf)
        return a, b, c

    a, b, c = frame(0)
    V0, V1, V2 = a, b + tau, c + 2 * tau
    steps = []
    for n in range(1, W):
        r = reach[n - 1]
        a, b, c = frame(n)
        # A force surviving at x: from one force, or from two of which the other ends.
        m11, off11 = running_min(V1, r, 0)
        rowarg = np.argmin(V2, axis=1)
        m21a, off21a = running_min(V2[cols, rowarg], r, 0)  # the survivor was slot 0
        colarg = np.argmin(V2, axis=0)
        m21b, off21b = running_min(V2[colarg, cols], r, 0)  # the survivor was slot 1
        chS = np.where(m21a < m11, 1, 0)
        mS = np.minimum(m11, m21a)
        chS = np.where(m21b < mS, 2, chS)
        mS = np.minimum(mS, m21b)
        # Everything ends: the best previous state of any kind.
        i1, i2 = int(np.argmin(V1)), int(np.argmin(V2))
        ends = [V0, float(V1[i1]), float(V2.flat[i2])]
        chE = int(np.argmin(ends))
        vE = ends[chE]
        m0, off0 = running_min(V2, r, 0)
        m22, off1 = running_min(m0, r, 1)
        # the best way into each pair state: both continue (0), the force at i (1) or
        # at j (2) continues and the other appears, or both appear (3)
        best2, ch2 = m22.copy(), np.zeros((M, M), dtype=np.int8)
        for code, cand in ((1, (mS + tau)[:, None]), (2, (mS + tau)[None, :])):
            better = cand < best2
            best2 = np.where(better, cand, best2)
            ch2[better] = code
        both = vE + 2 * tau
        ch2[both < best2] = 3
        best2 = np.minimum(best2, both)
        ch1 = (vE + tau < mS).astype(np.int8)
        best1 = np.minimum(mS, vE + tau)
        steps.append(dict(off11=off11, rowarg=rowarg, colarg=colarg, off21a=off21a,
                          off21b=off21b, chS=chS, chE=chE, i1=i1,
                          i2=tuple(int(v) for v in np.unravel_index(i2, (M, M))),
                          off0=off0, off1=off1, ch2=ch2, ch1=ch1))
        V0, V1, V2 = a + vE, b + best1, c + best2
    finals = [V0, float(np.min(V1)), float(np.min(V2))]
    fam = int(np.argmin(finals))
    state: tuple[int, ...] = ((), (int(np.argmin(V1)),), tuple(
        int(v) for v in np.unravel_index(int(np.argmin(V2)), (M, M))))[fam]
    fresh = iter(range(10**9))
    labels = tuple(next(fresh) for _ in state)
    supports, labs = [state], [labels]

    def survivor(st, x: int, label: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """The previous state of a force now at x that survived (label kept)."""
        ch = int(st["chS"][x])
        if ch == 0:
            return (x + int(st["off11"][x]),), (label,)
        if ch == 1:
            i0 = x + int(st["off21a"][x])
            return (i0, int(st["rowarg"][i0])), (label, next(fresh))
        j0 = x + int(st["off21b"][x])
        return (int(st["colarg"][j0]), j0), (next(fresh), label)

    def ended(st) -> tuple[tuple[int, ...], tuple[int, ...]]:
        prev = ((), (st["i1"],), st["i2"])[st["chE"]]
        return prev, tuple(next(fresh) for _ in prev)

    for n in range(W - 1, 0, -1):
        st = steps[n - 1]
        if len(state) == 0:
            prev, plab = ended(st)
        elif len(state) == 1:
            j = state[0]
            prev, plab = survivor(st, j, labels[0]) if st["ch1"][j] == 0 else ended(st)
        else:
            i, j = state
            ch = int(st["ch2"][i, j])
            if ch == 0:
                jj = j + int(st["off1"][i, j])
                prev, plab = (i + int(st["off0"][i, jj]), jj), labels
            elif ch == 1:
                prev, plab = survivor(st, i, labels[0])
            elif ch == 2:
                prev, plab = survivor(st, j, labels[1])
            else:
                prev, plab = ended(st)
        state, labels = prev, plab
        supports.append(state)
        labs.append(labels)
    return TrackPath(supports[::-1], labs[::-1], float(finals[fam]))
