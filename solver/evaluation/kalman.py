"""The plain baseline for sequences: single-frame results, Hungarian association, a Kalman
filter and a Rauch–Tung–Striebel smoother per track.

What a user would build over the per-frame replies of ``/v1/estimate`` (``method:
global``) instead of the pooled ``sequence`` method; :mod:`benchmarks.sequence` scores it
as the mode ``kalman`` beside single frames, ``sequence`` and ``causal``.

**Association.** Frame by frame, the tracks alive are predicted to the frame's time and
matched to its detections by the Hungarian method (``scipy.optimize.linear_sum_assignment``)
on the cost ``|s_pred − s_det|`` (mm); a pair costing more than the gate (8 mm) is not
matched. A detection left unmatched starts a track; a track left unmatched coasts on its
prediction and ends after more than ``max_misses`` consecutive misses (its trailing
misses are cut off). Tracks with fewer than ``min_hits`` detections are dropped.

**Filter.** Per track the state is ``x = [s, ṡ, F_1 … F_d]`` (mm, mm/s, mN; d = 2 or 3,
the global force components): constant velocity along the wire and a random walk of each
force component, independent. Between frames ``Δ = t_k − t_{k−1}`` (s)::

    x_k = A x_{k−1} + w_k,   A = blockdiag([[1, Δ], [0, 1]], I_d),
    w_k ~ N(0, Q),            Q = blockdiag(q_a [[Δ³/3, Δ²/2], [Δ²/2, Δ]], q_F Δ I_d),
    z_k = H x_k + v_k,        H = [[1, 0, 0], [0, 0, I_d]],
    v_k ~ N(0, R_k),          R_k = diag(σ_s², σ_F² I_d),

with ``q_a`` the white-acceleration density (mm²/s³) and ``q_F`` the force's random-walk
density (mN²/s). Each detection is measured with its own 95 % intervals: ``σ_s = (s_hi −
s_lo) / (2 · 1.96)`` from ``s_ci95_range_mm`` and ``σ_F = (|F|_hi − |F|_lo) / (2 · 1.96)``
from ``ci95_range_mN`` for every component. A track starts at ``x = [s, 0, F]``, ``P =
diag(σ_s², σ_v0², σ_F² I_d)``. Predict ``x⁻ = A x``, ``P⁻ = A P Aᵀ + Q``; update ``S = H P⁻
Hᵀ + R``, ``K = P⁻ Hᵀ S⁻¹``, ``x = x⁻ + K (z − H x⁻)``, ``P = (I − K H) P⁻ (I − K H)ᵀ + K R
Kᵀ`` (Joseph form); a missed frame keeps ``x = x⁻``, ``P = P⁻``.

**Smoother** (RTS, backwards over the track's frames)::

    C_k = P_k Aᵀ (P⁻_{k+1})⁻¹,
    x^s_k = x_k + C_k (x^s_{k+1} − x⁻_{k+1}),   P^s_k = P_k + C_k (P^s_{k+1} − P⁻_{k+1}) C_kᵀ.

**Output** per frame: every track whose span (first to last detection) holds the frame,
with its smoothed ``s_mm``, ``force_mN``, ``magnitude_mN = |F^s|``, the 95 % intervals
``s ± 1.96 √P^s_ss`` and ``|F^s| ± 1.96 √(uᵀ P^s_FF u)`` (u = F^s / |F^s|, the lower end
clipped at 0) and ``track_id`` (0, 1, … by birth); a missed frame inside the span is filled
by the smoother.

**Parameters** ``q_a``, ``q_F``, ``min_hits`` and ``max_misses`` were chosen on *training*
sequences, never on the reported ones: ``python benchmarks/kalman_tune.py`` draws
``TRAIN_PER_SCENARIO`` sequences per scenario from ``make_sequences(TRAIN_SEED + 101 k, …)``
(k the scenario's index in ``SCENARIOS``; noise ``default_rng([TRAIN_SEED, k, j])``, 0.1 mm
white), solves every frame alone (``global``) and picks the grid point (:data:`GRID`)
minimizing :func:`objective` over all frames (:data:`DEFAULT`); :data:`SMOOTH` is the same
choice on the same sequences with the benchmark's smooth error (``--noise smooth``).
``benchmarks/sequence.py`` reports seeds ``REPORTED_SEED + 101 k`` (its ``--seed``, default
2026; noise ``default_rng([2026, k, j])``), disjoint from the training seeds. The gate
(8 mm) and ``σ_v0`` are fixed, not tuned.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import product
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["DEFAULT", "GRID", "PARAMS_BY_NOISE", "SMOOTH", "KalmanParams", "Track", "objective",
           "score_all_frames", "smooth_sequence", "track_detections"]

Z95 = 1.959963984540054
SCORE_GATE_MM = 15.0        # issue 22's matching gate for score_all_frames
TRAIN_SEED = 7001           # training sequences: TRAIN_SEED + 101 k, k = scenario index
TRAIN_PER_SCENARIO = 3      # 27 training sequences of 12 frames
REPORTED_SEED = 2026        # benchmarks/sequence.py --seed (default): the reported ones
GATE_MM = 8.0               # association gate on |Δs|
VELOCITY_SIGMA0_MM_S = 30.0  # prior σ of ṡ at birth (2 mm/frame at 15 frames/s)
# A detection without intervals (never seen from ``global``): these measurement σ's.
FALLBACK_SIGMA_S_MM, FALLBACK_REL_SIGMA_F = 3.0, 0.5
MIN_SIGMA_S_MM, MIN_SIGMA_F_MN = 0.01, 0.1

# Chosen by ``python benchmarks/kalman_tune.py`` (2026-12-23) on the 27 training sequences
# (seeds TRAIN_SEED + 101 k, 0.1 mm white noise): the point of GRID with the least
# objective() over all their frames, of its 315 (11.3; single frames 18.2; see
# docs/benchmarks.md, Sequences).
ACCEL_PSD_MM2_S3 = 1.0e4    # q_a: σ(Δṡ) = 26 mm/s a frame at 15 frames/s
FORCE_PSD_MN2_S = 1.0e4     # q_F: σ(ΔF_i) = 26 mN a frame
MIN_HITS = 3                # tracks seen in fewer frames are dropped
MAX_MISSES = 2              # a track ends after more than this many missed frames in a row

GRID: dict[str, tuple[float, ...]] = {
    "accel_psd_mm2_s3": (1.0, 10.0, 100.0, 1.0e3, 1.0e4, 1.0e5, 1.0e6),
    "force_psd_mN2_s": (100.0, 1.0e3, 1.0e4, 1.0e5, 1.0e6),
    "min_hits": (1, 2, 3),
    "max_misses": (1, 2, 3),
}


@dataclass(frozen=True)
class KalmanParams:
    """The baseline's settings.

    Attributes
    ----------
    accel_psd_mm2_s3 : float
        ``q_a``, white-acceleration density of ``s`` (mm²/s³).
    force_psd_mN2_s : float
        ``q_F``, random-walk density of each force component (mN²/s).
    min_hits : int
        Tracks with fewer detections are dropped.
    gate_mm : float
        Association gate on ``|s_pred − s_det|`` (mm).
    max_misses : int
        A track ends after more than this many consecutive missed frames.
    velocity_sigma0_mm_s : float
        Prior σ of ``ṡ`` at a track's birth (mm/s).
    """

    accel_psd_mm2_s3: float = ACCEL_PSD_MM2_S3
    force_psd_mN2_s: float = FORCE_PSD_MN2_S
    min_hits: int = MIN_HITS
    gate_mm: float = GATE_MM
    max_misses: int = MAX_MISSES
    velocity_sigma0_mm_s: float = VELOCITY_SIGMA0_MM_S


DEFAULT = KalmanParams()
# The same tuning on the same training sequences with the benchmark's smooth error (0.1 mm
# peak, 20–40 mm wavelengths, normal to the wire, plus 0.1 mm white):
# ``python benchmarks/kalman_tune.py --noise smooth`` (2026-12-23). DEFAULT ranks 256 of 315.
SMOOTH = KalmanParams(accel_psd_mm2_s3=1.0e5, force_psd_mN2_s=1.0e5, min_hits=1, max_misses=3)
PARAMS_BY_NOISE = {"white": DEFAULT, "smooth": SMOOTH}


def grid_params(grid: Mapping[str, Sequence[float]] = GRID) -> list[KalmanParams]:
    """Every grid point of ``grid`` as :class:`KalmanParams` (the other fields default)."""
    keys = list(grid)
    return [KalmanParams(**{k: (int(v) if k in ("min_hits", "max_misses") else float(v))
                            for k, v in zip(keys, vals, strict=True)})
            for vals in product(*(grid[k] for k in keys))]


def objective(summary: Mapping[str, float]) -> float:
    """The training criterion: mean position error (mm) + mean relative error on forces
    ≥ 50 mN (%) + 0.1 × the frames whose count is wrong (%).

    ``summary`` holds ``position_mm``, ``rel_ge50_%`` and ``count_right_%`` scored over
    *all* frames as issue 22 scores (``benchmarks/kalman_tune.py``): estimates matched to
    the true forces by the Hungarian method on |Δs| within 15 mm, a missed force counting
    100 %. (Over the count-right frames only, as ``benchmarks/sequence.py`` scores, a
    setting that drops or splits the hard frames' tracks would buy its errors with its
    count.)"""
    return (float(summary["position_mm"]) + float(summary["rel_ge50_%"])
            + 0.1 * (100.0 - float(summary["count_right_%"])))


def score_all_frames(truth: Sequence[Any], replies: Sequence[Sequence[Mapping[str, Any]]],
                     gate_mm: float = SCORE_GATE_MM) -> dict[str, float]:
    """Issue 22's figures over every frame of the sequences: estimates matched one to one
    to the true forces by the Hungarian method on |Δs|, a pair counting only within
    ``gate_mm``; count right = every true force matched and no estimate left over.

    Parameters
    ----------
    truth : list of Sequence
        :class:`~rodforce.solver.evaluation.sequences.Sequence` (its frames' truth).
    replies : list of list of dict
        Per sequence, per frame, a reply entry (``forces`` with ``s_mm`` mm and
        ``magnitude_mN``, optionally ``ci95_range_mN`` and ``identifiable``; ``{"error":
        ...}``: no forces).

    Returns
    -------
    dict
        ``count_right_%``, ``position_mm`` (mean over matched forces), ``rel_ge50_%`` (mean
        over true forces ≥ 50 mN, a missed force 100 %), ``spurious_per_frame``,
        ``width_ge50`` (median (hi − lo) / ‖F‖ of matched forces ≥ 50 mN) and
        ``unidentifiable_ge100_%`` (matched forces ≥ 100 mN at ≥ 20 mm from the tip
        flagged ``identifiable: false``).
    """
    pos, rel, mag, right, spurious, n = [], [], [], 0, 0, 0
    width, loose = [], []
    for seq, reps in zip(truth, replies, strict=True):
        for fr, rep in zip(seq.frames, reps, strict=True):
            n += 1
            st = np.asarray(fr.true_s_mm, float)
            mt = np.array([float(np.linalg.norm(f)) for f in fr.true_forces_mN])
            forces = rep.get("forces", [])
            se = np.array([f["s_mm"] for f in forces], float)
            me = np.array([f["magnitude_mN"] for f in forces], float)
            r = np.ones(len(st))
            pairs = 0
            if len(st) and len(se):
                cost = np.abs(st[:, None] - se[None, :])
                far = cost > gate_mm
                # 1e6 per far pair (> any sum of |Δs| on a 200 mm wire): as many pairs
                # within the gate as possible, then the least total |Δs|
                rows, cols = linear_sum_assignment(np.where(far, 1e6 + cost, cost))
                for k, j in zip(rows, cols, strict=True):
                    if not far[k, j]:
                        pairs += 1
                        r[k] = abs(me[j] - mt[k]) / mt[k]
                        pos.append(cost[k, j])
                        ci = forces[j].get("ci95_range_mN")
                        if ci is not None and mt[k] >= 50.0:
                            width.append((ci[1] - ci[0]) / mt[k])
                        if mt[k] >= 100.0 and st[k] >= 20.0:
                            loose.append(forces[j].get("identifiable") is False)
            rel += r.tolist()
            mag += mt.tolist()
            right += pairs == len(st) == len(se)
            spurious += len(se) - pairs
    rel_a, big = np.array(rel), np.array(mag) >= 50.0
    return {"count_right_%": 100.0 * right / max(n, 1),
            "position_mm": float(np.mean(pos)) if pos else np.nan,
            "rel_ge50_%": 100.0 * float(np.mean(rel_a[big])) if big.any() else np.nan,
            "spurious_per_frame": spurious / max(n, 1),
            "width_ge50": float(np.median(width)) if width else np.nan,
            "unidentifiable_ge100_%": 100.0 * float(np.mean(loose)) if loose else np.nan}


@dataclass
class Track:
    """One track's forward pass, over its frames ``first … first + len(x) − 1``.

    Attributes
    ----------
    first : int
        Frame index of its birth.
    x_pred, P_pred : list of ndarray (n,), (n, n)
        Predicted state and covariance per frame (the birth frame's: the prior).
    x, P : list of ndarray (n,), (n, n)
        Filtered state and covariance per frame; n = 2 + d (mm, mm/s, mN).
    hit : list of bool
        Whether a detection was associated in that frame.
    misses : int
        Consecutive missed frames at the end.
    """

    first: int
    x_pred: list[np.ndarray] = field(default_factory=list)
    P_pred: list[np.ndarray] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)
    P: list[np.ndarray] = field(default_factory=list)
    hit: list[bool] = field(default_factory=list)
    misses: int = 0
    ended: bool = False

    @property
    def hits(self) -> int:
        return int(sum(self.hit))

    def trim(self) -> None:
        """Cut off the trailing missed frames."""
        while self.hit and not self.hit[-1]:
            for lst in (self.x_pred, self.P_pred, self.x, self.P, self.hit):
                lst.pop()


def _measurement(det: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """``z = [s, F]`` (1 + d,) and the diagonal of ``R`` (1 + d,) of one detection."""
    f = np.asarray(det["force_mN"], dtype=float)
    z = np.concatenate([[float(det["s_mm"])], f])
    sr, fr = det.get("s_ci95_range_mm"), det.get("ci95_range_mN")
    sig_s = (sr[1] - sr[0]) / (2 * Z95) if sr else FALLBACK_SIGMA_S_MM
    sig_f = ((fr[1] - fr[0]) / (2 * Z95) if fr
             else FALLBACK_REL_SIGMA_F * float(np.linalg.norm(f)))
    sig_s, sig_f = max(sig_s, MIN_SIGMA_S_MM), max(sig_f, MIN_SIGMA_F_MN)
    return z, np.concatenate([[sig_s**2], np.full(f.size, sig_f**2)])


def _model(dt: float, d: int, p: KalmanParams) -> tuple[np.ndarray, np.ndarray]:
    """Transition ``A`` and process noise ``Q`` ((2 + d, 2 + d)) over ``dt`` seconds."""
    n = 2 + d
    A = np.eye(n)
    A[0, 1] = dt
    Q = np.zeros((n, n))
    qa = p.accel_psd_mm2_s3
    Q[:2, :2] = qa * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    Q[2:, 2:] = p.force_psd_mN2_s * dt * np.eye(d)
    return A, Q


def _update(x: np.ndarray, P: np.ndarray, z: np.ndarray, r: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update (Joseph form) with ``z = H x + v``, ``v ~ N(0, diag(r))``."""
    n = x.size
    H = np.zeros((n - 1, n))
    H[0, 0] = 1.0
    H[1:, 2:] = np.eye(n - 2)
    R = np.diag(r)
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    IKH = np.eye(n) - K @ H
    return x + K @ (z - H @ x), IKH @ P @ IKH.T + K @ R @ K.T


def track_detections(
    frames: Sequence[Sequence[Mapping[str, Any]] | None],
    t_s: Sequence[float],
    params: KalmanParams = DEFAULT,
) -> list[Track]:
    """The forward pass: association and the Kalman filter over a sequence.

    Parameters
    ----------
    frames : list (F,) of list of dict, or None
        Per frame its detections, each with ``s_mm`` (mm), ``force_mN`` (d,) mN,
        ``ci95_range_mN`` [lo, hi] mN and ``s_ci95_range_mm`` [lo, hi] mm (either may be
        None: fallback σ's); ``None`` for a frame that could not be solved (no detection).
    t_s : array_like (F,)
        Frame times (s), increasing.
    params : KalmanParams

    Returns
    -------
    list of Track
        Every track started (before the ``min_hits`` filter), trailing misses cut off.
    """
    if len(frames) != len(t_s):
        raise ValueError(f"{len(frames)} frames but {len(t_s)} times")
    tracks: list[Track] = []
    for k, dets in enumerate(frames):
        meas = [_measurement(d) for d in (dets or [])]
        alive = [tr for tr in tracks if not tr.ended]
        for tr in alive:  # predict every live track to this frame
            A, Q = _model(float(t_s[k]) - float(t_s[k - 1]), tr.x[-1].size - 2, params)
            tr.x_pred.append(A @ tr.x[-1])
            tr.P_pred.append(A @ tr.P[-1] @ A.T + Q)
        pairs: list[tuple[int, int]] = []
        if alive and meas:
            cost = np.abs(np.array([tr.x_pred[-1][0] for tr in alive])[:, None]
                          - np.array([z[0] for z, _ in meas])[None, :])
            rows, cols = linear_sum_assignment(np.where(cost <= params.gate_mm, cost, 1e9))
            pairs = [(i, j) for i, j in zip(rows, cols, strict=True)
                     if cost[i, j] <= params.gate_mm]
        matched = dict(pairs)
        for i, tr in enumerate(alive):
            if i in matched:
                z, r = meas[matched[i]]
                x, P = _update(tr.x_pred[-1], tr.P_pred[-1], z, r)
                tr.misses = 0
            else:
                x, P = tr.x_pred[-1], tr.P_pred[-1]
                tr.misses += 1
            tr.x.append(x)
            tr.P.append(P)
            tr.hit.append(i in matched)
            if tr.misses > params.max_misses:
                tr.ended = True
                tr.trim()
        used = set(matched.values())
        for j, (z, r) in enumerate(meas):
            if j in used:
                continue
            x0 = np.concatenate([[z[0], 0.0], z[1:]])
            P0 = np.diag(np.concatenate([[r[0], params.velocity_sigma0_mm_s**2], r[1:]]))
            tr = Track(first=k, x_pred=[x0], P_pred=[P0], x=[x0], P=[P0], hit=[True])
            tracks.append(tr)
    for tr in tracks:
        tr.trim()
    return tracks


def rts_smooth(track: Track, t_s: Sequence[float], params: KalmanParams = DEFAULT
               ) -> tuple[np.ndarray, np.ndarray]:
    """Rauch–Tung–Striebel smoother over one track's frames.

    Parameters
    ----------
    track : Track
        From :func:`track_detections`.
    t_s : array_like (F,)
        The sequence's frame times (s).

    Returns
    -------
    xs : ndarray (m, 2 + d)
        Smoothed states (mm, mm/s, mN), one row per frame of the track's span.
    Ps : ndarray (m, 2 + d, 2 + d)
        Their covariances.
    """
    m = len(track.x)
    xs, Ps = np.array(track.x), np.array(track.P)
    d = xs.shape[1] - 2
    for i in range(m - 2, -1, -1):
        k = track.first + i
        A, _ = _model(float(t_s[k + 1]) - float(t_s[k]), d, params)
        C = np.linalg.solve(track.P_pred[i + 1], A @ track.P[i]).T  # P_k Aᵀ (P⁻_{k+1})⁻¹
        xs[i] = track.x[i] + C @ (xs[i + 1] - track.x_pred[i + 1])
        Ps[i] = track.P[i] + C @ (Ps[i + 1] - track.P_pred[i + 1]) @ C.T
    return xs, Ps


def smooth_sequence(
    frames: Sequence[Sequence[Mapping[str, Any]] | None],
    t_s: Sequence[float],
    params: KalmanParams = DEFAULT,
) -> list[list[dict[str, Any]]]:
    """The baseline's answer: smoothed forces per frame, with track ids.

    Parameters
    ----------
    frames : list (F,) of list of dict, or None
        Per frame the single-frame detections (see :func:`track_detections`).
    t_s : array_like (F,)
        Frame times (s).
    params : KalmanParams

    Returns
    -------
    list (F,) of list of dict
        Per frame, sorted by ``s_mm``: ``{"s_mm", "force_mN" (d,), "magnitude_mN",
        "ci95_range_mN", "s_ci95_range_mm", "velocity_mm_s", "track_id", "detected"}``
        (mm, mN, mm/s), the fields a ``/v1/estimate`` reply's forces carry for scoring.
    """
    out: list[list[dict[str, Any]]] = [[] for _ in frames]
    kept = [tr for tr in track_detections(frames, t_s, params)
            if tr.hits >= max(params.min_hits, 1)]
    for tid, tr in enumerate(kept):
        xs, Ps = rts_smooth(tr, t_s, params)
        for i, (x, P) in enumerate(zip(xs, Ps, strict=True)):
            f = x[2:]
            mag = float(np.linalg.norm(f))
            u = f / mag if mag > 0 else np.zeros_like(f)
            sm = float(np.sqrt(max(u @ P[2:, 2:] @ u, 0.0)))
            ss = float(np.sqrt(max(P[0, 0], 0.0)))
            out[tr.first + i].append({
                "s_mm": float(x[0]), "force_mN": f.tolist(), "magnitude_mN": mag,
                "ci95_range_mN": [max(mag - Z95 * sm, 0.0), mag + Z95 * sm],
                "s_ci95_range_mm": [float(x[0]) - Z95 * ss, float(x[0]) + Z95 * ss],
                "velocity_mm_s": float(x[1]), "track_id": tid, "detected": tr.hit[i]})
    for fr in out:
        fr.sort(key=lambda f: f["s_mm"])
    return out
