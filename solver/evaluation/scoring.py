"""Accuracy scoring against ground truth: matching, per-force errors, the paper's Table I.

Estimated forces are matched to true ones by position (Hungarian assignment on
|s_est − s_true|); a true force left unmatched counts as missed (its whole
magnitude is the magnitude error), an unmatched estimate as spurious.

:func:`score_gated` / :func:`pool_gated` score as issue 22 states: the same assignment
with a 15 mm gate (a pair farther apart counts as a miss and a spurious estimate), count
right only when every true force is matched and no estimate is left over, coverage and
interval width over matched forces.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment


@dataclass
class FrameScore:
    """Errors of one frame; arrays have one entry per true force (mN, mm, %)."""

    true_magnitude: np.ndarray
    magnitude_error: np.ndarray
    relative_error_pct: np.ndarray
    position_error: np.ndarray  # nan for a missed force
    normal_error: np.ndarray
    tangential_error: np.ndarray
    n_true: int
    n_est: int
    time_ms: float = 0.0
    # Per true force: 1.0 if the matched estimate's 95 % interval holds the truth, 0.0 if
    # not, nan for a missed force or an estimate without that interval.
    magnitude_covered: np.ndarray | None = None
    position_covered: np.ndarray | None = None

    @property
    def count_right(self) -> bool:
        return self.n_true == self.n_est


def score_frame(
    s_true: np.ndarray,
    f_true: np.ndarray,
    s_est: np.ndarray,
    f_est: np.ndarray,
    tangents_true: np.ndarray,
    time_ms: float = 0.0,
    magnitude_ranges: np.ndarray | None = None,
    position_ranges: np.ndarray | None = None,
) -> FrameScore:
    """Score one frame.

    Parameters
    ----------
    s_true : (K,) mm; f_true : (K, d) mN; s_est : (J,) mm; f_est : (J, d) mN
    tangents_true : (K, d) unit tangents at the true contacts, to split each error
        into normal and tangential parts.
    magnitude_ranges, position_ranges : (J, 2) or None
        The estimates' 95 % intervals [lo, hi] (mN, mm; rows of nan: none), to record
        whether each matched truth lies inside.
    """
    s_true, s_est = np.asarray(s_true, float), np.asarray(s_est, float)
    f_true = np.asarray(f_true, float).reshape(len(s_true), -1)
    f_est = np.asarray(f_est, float).reshape(len(s_est), -1)
    K = len(s_true)
    mag = np.linalg.norm(f_true, axis=1)
    mag_err = mag.copy()
    pos_err = np.full(K, np.nan)
    nrm_err = np.empty(K)
    tan_err = np.empty(K)
    ft_true = np.einsum("kd,kd->k", f_true, tangents_true)
    fn_true = f_true - ft_true[:, None] * tangents_true
    nrm_err[:] = np.linalg.norm(fn_true, axis=1)
    tan_err[:] = np.abs(ft_true)
    covered = {"mag": np.full(K, np.nan), "pos": np.full(K, np.nan)}
    ranges = {"mag": magnitude_ranges, "pos": position_ranges}
    if K and len(s_est):
        rows, cols = linear_sum_assignment(np.abs(s_true[:, None] - s_est[None, :]))
        for k, j in zip(rows, cols, strict=True):
            diff = f_est[j] - f_true[k]
            t = tangents_true[k]
            mag_err[k] = abs(np.linalg.norm(f_est[j]) - mag[k])
            pos_err[k] = abs(s_est[j] - s_true[k])
            tan_err[k] = abs(diff @ t)
            nrm_err[k] = np.linalg.norm(diff - (diff @ t) * t)
            for key, truth in (("mag", mag[k]), ("pos", s_true[k])):
                if ranges[key] is not None and np.all(np.isfinite(ranges[key][j])):
                    lo, hi = ranges[key][j]
                    covered[key][k] = float(lo <= truth <= hi)
    return FrameScore(
        true_magnitude=mag,
        magnitude_error=mag_err,
        relative_error_pct=100.0 * mag_err / np.maximum(mag, 1e-12),
        position_error=pos_err,
        normal_error=nrm_err,
        tangential_error=tan_err,
        n_true=K,
        n_est=len(s_est),
        time_ms=time_ms,
        magnitude_covered=covered["mag"],
        position_covered=covered["pos"],
    )


@dataclass
class Summary:
    """Pooled errors over many frames."""

    frames: list[FrameScore] = field(default_factory=list)

    def add(self, score: FrameScore) -> None:
        self.frames.append(score)

    def _cat(self, name: str) -> np.ndarray:
        vals = [getattr(f, name) for f in self.frames]
        return np.concatenate(vals) if vals else np.zeros(0)

    @property
    def count_right_rate(self) -> float:
        return float(np.mean([f.count_right for f in self.frames])) if self.frames else 0.0

    def mean_relative_pct(self, min_mN: float = 0.0) -> float:
        rel, mag = self._cat("relative_error_pct"), self._cat("true_magnitude")
        sel = mag >= min_mN
        return float(np.mean(rel[sel])) if np.any(sel) else float("nan")

    def mean_magnitude_error(self) -> float:
        return float(np.mean(self._cat("magnitude_error")))

    def mean_position_error(self) -> float:
        """Mean over matched forces (mm); missed forces are counted by the count rate."""
        pos = self._cat("position_error")
        return float(np.nanmean(pos)) if np.any(np.isfinite(pos)) else float("nan")

    def coverage(self, which: str = "position", count_right_only: bool = True
                 ) -> tuple[int, int]:
        """(covered, total) matched true forces inside their estimate's 95 % interval,
        ``which`` = "position" or "magnitude", over the frames whose count is right (a
        merged pair's estimate describes neither force) unless ``count_right_only`` is
        False."""
        hit = total = 0
        for f in self.frames:
            cov = getattr(f, f"{which}_covered")
            if cov is None or (count_right_only and not f.count_right):
                continue
            ok = np.isfinite(cov)
            hit += int(np.sum(cov[ok]))
            total += int(np.sum(ok))
        return hit, total

    def table(self) -> dict[str, np.ndarray]:
        """The paper's Table I rows: mean, min, Q1, median, Q3, max."""
        rows = {
            "Force magnitude relative [%]": self._cat("relative_error_pct"),
            "Force magnitude [mN]": self._cat("magnitude_error"),
            "Force position [mm]": self._cat("position_error"),
            "Normal force [mN]": self._cat("normal_error"),
            "Tangential force [mN]": self._cat("tangential_error"),
            "Time per frame [ms]": np.array([f.time_ms for f in self.frames]),
        }
        out = {}
        for name, v in rows.items():
            v = v[np.isfinite(v)]
            if len(v) == 0:
                out[name] = np.full(6, np.nan)
                continue
            q = np.percentile(v, [0, 25, 50, 75, 100])
            out[name] = np.array([v.mean(), q[0], q[1], q[2], q[3], q[4]])
        return out


def format_table(summaries: dict[str, Summary]) -> str:
    """Markdown: one Table I block per method, plus count-right rate and headline means."""
    lines = []
    for method, summ in summaries.items():
        lines.append(f"### {method}  (frames: {len(summ.frames)}, "
                     f"count right: {100 * summ.count_right_rate:.0f} %, "
                     f"mean rel. error >= 50 mN: {summ.mean_relative_pct(50):.2f} %, "
                     f"all: {summ.mean_relative_pct():.2f} %, "
                     f"mean |F| error: {summ.mean_magnitude_error():.2f} mN)")
        lines.append("")
        lines.append("| Error | mean | min | Q1 | median | Q3 | max |")
        lines.append("|---|---|---|---|---|---|---|")
        for name, row in summ.table().items():
            lines.append(f"| {name} | " + " | ".join(f"{v:.2f}" for v in row) + " |")
        lines.append("")
    return "\n".join(lines)


GATE_MM = 15.0
"""Issue 22's matching gate: an estimate pairs with a true force only within 15 mm."""


@dataclass
class GatedScore:
    """One frame scored as issue 22 states ("How the figures are scored").

    Estimates are matched one to one to the true forces by the Hungarian method on
    |Δs|, a pair counting only within ``gate_mm``. Arrays have one entry per true
    force (K,).

    Attributes
    ----------
    true_magnitude_mN : ndarray (K,)
    relative_error : ndarray (K,)
        ``|‖F̂‖ − ‖F‖| / ‖F‖`` (fraction) of the matched estimate; 1.0 for a missed force.
    position_error_mm : ndarray (K,)
        ``|ŝ − s|`` (mm); nan for a missed force.
    covered : ndarray (K,)
        1.0 if the true magnitude lies in the matched estimate's ``ci95_range_mN``, 0.0 if
        not; nan for a missed force or an estimate without an interval.
    width_ratio : ndarray (K,)
        ``(hi − lo) / ‖F‖`` of that interval; nan as for ``covered``.
    n_true, n_est, n_matched : int
    time_ms : float
    """

    true_magnitude_mN: np.ndarray
    relative_error: np.ndarray
    position_error_mm: np.ndarray
    covered: np.ndarray
    width_ratio: np.ndarray
    n_true: int
    n_est: int
    n_matched: int
    time_ms: float = 0.0
    unidentifiable: np.ndarray | None = None
    """(K,): 1.0 where the matched estimate says ``identifiable: false``, 0.0 where true;
    nan for a missed force or no flag; None when not scored."""
    true_s_mm: np.ndarray | None = None

    @property
    def count_right(self) -> bool:
        """Every true force matched and no estimate left over."""
        return self.n_matched == self.n_true == self.n_est

    @property
    def spurious(self) -> int:
        """Estimates left unmatched."""
        return self.n_est - self.n_matched


def gated_match(s_true: np.ndarray, s_est: np.ndarray, gate_mm: float = GATE_MM
                ) -> list[tuple[int, int]]:
    """Pairs ``(k, j)`` of true force k and estimate j: the Hungarian assignment on
    ``|s_true − s_est|`` (mm) that matches as many pairs within ``gate_mm`` as possible,
    then the smallest total |Δs|; pairs farther apart than the gate are dropped."""
    s_true, s_est = np.asarray(s_true, float), np.asarray(s_est, float)
    if not len(s_true) or not len(s_est):
        return []
    cost = np.abs(s_true[:, None] - s_est[None, :])
    far = cost > gate_mm
    # A far pair costs the same whatever its distance, more than all near pairs together:
    # the assignment first matches as many near pairs as it can.
    big = 1.0 + float(cost[~far].sum()) if np.any(~far) else 1.0
    rows, cols = linear_sum_assignment(np.where(far, big, cost))
    return [(int(k), int(j)) for k, j in zip(rows, cols, strict=True) if not far[k, j]]


def score_gated(s_true: np.ndarray, magnitude_true_mN: np.ndarray, s_est: np.ndarray,
                magnitude_est_mN: np.ndarray, ranges_mN: np.ndarray | None = None,
                time_ms: float = 0.0, gate_mm: float = GATE_MM,
                identifiable: list[bool | None] | None = None) -> GatedScore:
    """Score one frame: ``s_true`` (K,) mm, ``magnitude_true_mN`` (K,), ``s_est`` (J,) mm,
    ``magnitude_est_mN`` (J,), ``ranges_mN`` (J, 2) the estimates' 95 % magnitude
    intervals (rows of nan: none), ``identifiable`` (J,) the estimates' flags."""
    mag = np.asarray(magnitude_true_mN, float)
    est = np.asarray(magnitude_est_mN, float)
    k_true = len(mag)
    rel = np.ones(k_true)
    pos, cov, width = (np.full(k_true, np.nan) for _ in range(3))
    pairs = gated_match(s_true, s_est, gate_mm)
    loose = None if identifiable is None else np.full(k_true, np.nan)
    for k, j in pairs:
        if loose is not None and identifiable[j] is not None:
            loose[k] = float(identifiable[j] is False)
        rel[k] = abs(est[j] - mag[k]) / max(mag[k], 1e-12)
        pos[k] = abs(float(s_est[j]) - float(s_true[k]))
        if ranges_mN is not None and np.all(np.isfinite(ranges_mN[j])):
            lo, hi = ranges_mN[j]
            cov[k] = float(lo <= mag[k] <= hi)
            width[k] = (hi - lo) / max(mag[k], 1e-12)
    return GatedScore(mag, rel, pos, cov, width, k_true, len(est), len(pairs), time_ms, loose,
                      np.asarray(s_true, float))


def pool_gated(scores: list[GatedScore], min_mN: float = 50.0) -> dict[str, float]:
    """Issue 22's figures over frames: ``count_right`` and ``coverage`` (fractions),
    ``spurious_per_frame``, ``position_mm`` (mean over matched forces),
    ``relative_min`` (mean over true forces ≥ ``min_mN``, missed ones 1.0),
    ``relative_all``, ``width_min`` (median over matched forces ≥ ``min_mN``),
    ``time_ms`` (median), ``frames``, ``forces``, ``unidentifiable_large`` (see
    :func:`_unidentifiable`); nan where nothing counts."""

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(s, name) for s in scores]) if scores else np.zeros(0)

    def mean(v: np.ndarray) -> float:
        v = v[np.isfinite(v)]
        return float(np.mean(v)) if len(v) else float("nan")

    mag, rel = cat("true_magnitude_mN"), cat("relative_error")
    width = cat("width_ratio")[mag >= min_mN]
    width = width[np.isfinite(width)]
    return {
        "frames": float(len(scores)),
        "forces": float(len(mag)),
        "count_right": mean(np.array([s.count_right for s in scores], float)),
        "spurious_per_frame": mean(np.array([s.spurious for s in scores], float)),
        "position_mm": mean(cat("position_error_mm")),
        "relative_min": mean(rel[mag >= min_mN]),
        "relative_all": mean(rel),
        "coverage": mean(cat("covered")),
        "width_min": float(np.median(width)) if len(width) else float("nan"),
        "time_ms": float(np.median([s.time_ms for s in scores])) if scores else float("nan"),
        "unidentifiable_large": _unidentifiable(scores),
    }


UNIDENTIFIABLE_MIN_MN, UNIDENTIFIABLE_MIN_S_MM = 100.0, 20.0
"""Issue 22's rule: ``identifiable: false`` must stay rare for forces of at least 100 mN
at least 20 mm from the tip."""


def _unidentifiable(scores: list[GatedScore]) -> float:
    """Share of matched true forces ≥ 100 mN at ≥ 20 mm from the tip whose estimate says
    ``identifiable: false`` (nan when none was scored)."""
    flags = [s.unidentifiable[(s.true_magnitude_mN >= UNIDENTIFIABLE_MIN_MN)
                              & (s.true_s_mm >= UNIDENTIFIABLE_MIN_S_MM)]
             for s in scores if s.unidentifiable is not None]
    v = np.concatenate(flags) if flags else np.zeros(0)
    v = v[np.isfinite(v)]
    return float(np.mean(v)) if len(v) else float("nan")
