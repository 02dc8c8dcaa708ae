"""Method ``sequence``: contacts that persist share their evidence across a window of frames.

A frame ``t`` is solved with the frames of its window: the ``W`` frames centred on it
(a recording, ``causal=False``) or the last ``W`` ending at it (``causal=True``, a live
stream). With each frame reduced on one candidate grid
(:mod:`rodforce.solver.methods.sequence_frames`, costs ``c_f`` in units of that frame's
σ²), the window's evidence for K forces is the least window cost over drift-bounded
paths of grid supports (:func:`rodforce.solver.search.window.best_path`, exact for
K ≤ 2; the third force is the best path given the pair's), each force present only in
the contiguous frames where it pays for itself (:func:`~rodforce.solver.search.window.best_span`):

    score_K = Σ_f c_f(active support of f) + Σ_k [τ + κ · |span_k|]

τ is the single-frame count penalty (the price of a position chosen along the grid,
once per contact, not per frame), κ the price of a force's magnitudes in each frame
it is present in: the 0.9 quantile of the largest of the 2r + 1 χ²_q gains its path
can pick from noise within the drift reach r (Bonferroni), q = d − ½ (the normal
components and a tangential part the search's prior shrinks). The count of frame ``t``
is that of the least score, its forces those whose span contains ``t``. A contact then
gets its position from the whole span: each frame of the span polishes its support off
the grid (re-linearized, as ``global`` does) and a straight-line trajectory ``s(f) = a +
b (f − t)``, ``|b|`` at most the drift bound, is fitted to those positions weighted by
their Fisher information; the forces of frame ``t`` are its own constrained fit at
``a``, and their 95 % intervals profile the position out with the other frames'
information on it added (a prior centred on the trajectory fitted without frame ``t``):
the intervals are the pooled data's. Each magnitude is then pooled along the span too,
by the same straight-line fit over the span frames' own magnitudes
(:mod:`rodforce.solver.methods.sequence_magnitudes`; ``Tracking.pool_magnitudes``).

What is proven (``solver.certificate``): the window paths of up to two forces are the
exact optimum over grid supports with the drift bound (friction relaxed, as the
single-frame search's bound does); a third force is the best given the pair's path; the
spans are exact given the paths.

Running it over a recording or a stream, and the track ids:
:mod:`rodforce.solver.methods.sequence_runner`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from rodforce.errors import InputError
from rodforce.solver.fit.support_fit import fit_support
from rodforce.solver.methods.common import point_noise_mm, result_from_fit
from rodforce.solver.methods.global_search import no_force_result
from rodforce.solver.methods.input_checks import output_notes
from rodforce.solver.methods.sequence_frames import FrameData
from rodforce.solver.methods.sequence_magnitudes import MagnitudeTrack, pool_magnitudes
from rodforce.solver.problem import Result
from rodforce.solver.search.window import best_path, best_span, best_track_path

__all__ = ["MAX_POOLED_FORCES", "MAX_WINDOW_FRAMES", "POLISH_RUNAWAY_DRIFTS",
           "POLISH_RUNAWAY_MM", "THREE_FORCE_SWEEPS", "Deadline", "DeadlineExceeded",
           "FrameAnswer", "Tracking", "WindowChoice", "decide", "finish_frame"]

MAX_WINDOW_FRAMES = 64
MAX_POOLED_FORCES = 3
POLISH_RUNAWAY_DRIFTS = 3.0
POLISH_RUNAWAY_MM = 2.0
"""A span frame's polished position farther from its grid cell than
``POLISH_RUNAWAY_DRIFTS × max_drift_mm_per_frame + POLISH_RUNAWAY_MM`` ran off to
another local minimum (a neighbouring contact's): its grid position is used instead."""


class DeadlineExceeded(Exception):
    """A frame's pooled search ran past its ``time_limit_ms``."""


@dataclass(frozen=True)
class Deadline:
    """When a frame's pooled search must stop: ``at_s`` on :func:`time.perf_counter`'s
    clock (None: no limit). :meth:`check` raises :class:`DeadlineExceeded` past it; the
    search calls it between its steps, so a frame overruns by at most one step."""

    at_s: float | None = None

    def check(self) -> None:
        if self.at_s is not None and time.perf_counter() > self.at_s:
            raise DeadlineExceeded


NO_DEADLINE = Deadline()


@dataclass(frozen=True)
class Tracking:
    """How frames share evidence.

    Attributes
    ----------
    window_frames : int
        Frames in a window (1: every frame alone).
    causal : bool
        Only the current and earlier frames (a live stream) instead of a centred window.
    max_drift_mm_per_frame : float
        How far a contact may move along the wire between consecutive frames (mm).
    pool_magnitudes : bool
        Pool each contact's magnitude along its span
        (:mod:`rodforce.solver.methods.sequence_magnitudes`); False: each frame's own.
    """

    window_frames: int = 8
    causal: bool = False
    max_drift_mm_per_frame: float = 2.0
    pool_magnitudes: bool = True

    def validate(self) -> None:
        w = self.window_frames
        if isinstance(w, bool) or int(w) != w or not 1 <= w <= MAX_WINDOW_FRAMES:
            raise InputError("tracking.window_frames",
                             f"must be an integer from 1 to {MAX_WINDOW_FRAMES}, got {w!r}")
        v = self.max_drift_mm_per_frame
        if not (math.isfinite(v) and 0 <= v <= 50):
            raise InputError("tracking.max_drift_mm_per_frame",
                             f"must be a number from 0 to 50 mm, got {v!r}")
        if not isinstance(self.pool_magnitudes, bool):
            raise InputError("tracking.pool_magnitudes",
                             f"must be true or false, got {self.pool_magnitudes!r}")


@dataclass
class WindowChoice:
    """The window's decision for its target frame.

    ``support`` (K,) grid indices of the forces present at the target; ``spans`` per
    present force the window positions of its span and its grid index in each of them.
    """

    support: tuple[int, ...]
    spans: list[list[tuple[int, int]]]
    scores: dict[str, float]  # window score of each explanation ("0-2", "3")

    @property
    def count(self) -> int:
        """Forces present at the target."""
        return len(self.spans)


def _reach(frames: list[FrameData], drift_mm: float) -> list[int]:
    step = float(np.median(np.diff(frames[0].grid))) if len(frames[0].grid) > 1 else 1.0
    return [int(math.ceil((b.index - a.index) * drift_mm / step - 1e-9))
            for a, b in zip(frames[:-1], frames[1:], strict=True)]


def decide(frames: list[FrameData], target: int, drift_mm: float,
           cache: dict | None = None, deadline: Deadline = NO_DEADLINE,
           max_forces: int | None = None) -> WindowChoice:
    """Count and support of ``frames[target]`` from its window ``frames`` (time order).

    Up to two forces: the exact birth-and-death path
    (:func:`~rodforce.solver.search.window.best_track_path`); three: the three-force path
    with each force's span, taken when its score is lower. ``cache`` keeps the paths of
    a window for the other targets of the same window and the same prices (a
    recording's first and last frames share one when their τ agree); its key holds
    everything the paths depend on, so the answer does not depend on which target
    asked first. ``max_forces`` caps the count below the constraints' (the
    deadline's fallback pools at most two).
    """
    fd_t = frames[target]
    count = fd_t.cs.count
    k_max = min(count.k_max, MAX_POOLED_FORCES if max_forces is None else max_forces)
    key = (tuple(f.index for f in frames), float(fd_t.tau), count.k_min, k_max,
           float(drift_mm))
    if cache is not None and key in cache:
        options = cache[key]
    else:
        options = _window_options(frames, target, drift_mm, deadline, k_max)
        if cache is not None:
            cache[key] = options
    W = len(frames)
    usable = {k: v for k, v in options.items() if len(v[2][target]) >= count.k_min}
    if not usable:
        raise InputError("contacts", "no support satisfies the count, spacing and range "
                         "constraints in this window")
    best = min(usable, key=lambda k: usable[k][0])
    _, supports, labels = usable[best]
    present = labels[target]
    spans = [[(n, int(supports[n][labels[n].index(lab)])) for n in range(W)
              if lab in labels[n]] for lab in present]
    return WindowChoice(tuple(int(i) for i in supports[target]), spans,
                        {k: v[0] for k, v in usable.items()})


def _window_options(frames: list[FrameData], target: int, drift_mm: float,
                    deadline: Deadline, k_max: int) -> dict:
    """The window's candidate explanations: ``{name: (score, supports, labels)}``."""
    fd_t = frames[target]
    k_min = fd_t.cs.count.k_min
    reach = _reach(frames, drift_mm)
    # A force's path may move by ``r`` cells each frame: its gain in a frame without it is
    # the largest of 2r + 1 χ²_q draws, so κ is the 0.9 quantile of that (Bonferroni).
    r = max(reach, default=0)
    kappa = float(chi2.isf(0.1 / (2 * r + 1), fd_t.gs.dim - 0.5))
    tau = fd_t.tau
    options: dict[str, tuple[float, list, list]] = {}
    if k_min <= 2:
        tp = best_track_path([float(f.costs[0]) for f in frames], [f.costs[1] for f in frames],
                             [f.costs[2] for f in frames], reach, kappa, tau, k_min,
                             min(k_max, 2))
        if np.isfinite(tp.cost):
            options["0-2"] = (tp.cost, tp.supports, tp.labels)
    if k_max >= 3:
        deadline.check()
        three = _three_force_option(frames, reach, kappa, tau, deadline)
        if three is not None:
            options["3"] = three
    return options


def _three_force_option(frames, reach, kappa, tau, deadline: Deadline
                        ) -> tuple[float, list, list] | None:
    """Three forces over the window, each present in its best span: ``(score, supports
    per frame, labels per frame)``, or None when one of them is nowhere worth its price."""
    W = len(frames)
    pair = best_path([f.costs[2] for f in frames], reach)
    path, full = _three_force_path(frames, pair.supports, reach, deadline)
    active = np.zeros((W, 3), dtype=bool)
    score = 0.0
    for k in range(3):
        gain = np.array([_without(frames[n], path[n], k) - full[n] for n in range(W)])
        a, b, _ = best_span(gain, kappa)
        if a < 0:
            return None
        active[a:b + 1, k] = True
        score += tau + kappa * (b - a + 1)
    score += sum(_cost(frames[n], path[n][active[n]], full[n], 3) for n in range(W))
    supports = [tuple(int(v) for v in path[n][active[n]]) for n in range(W)]
    labels = [tuple(int(k) for k in np.flatnonzero(active[n])) for n in range(W)]
    return score, supports, labels


THREE_FORCE_SWEEPS = 2


def _three_force_path(frames: list[FrameData], pair: np.ndarray, reach: list[int],
                      deadline: Deadline) -> tuple[np.ndarray, np.ndarray]:
    """A path of three forces: the best third given the pair's path, then each force's
    path again given the other two, and each pair's given the third
    (:data:`THREE_FORCE_SWEEPS` sweeps of block coordinate descent; each step is an
    exact path, so the window cost never rises). The pair moves are there because two
    forces whose magnitudes trade against each other only move together."""
    W = len(frames)
    third = best_path(_per_frame(frames, lambda n, f: f.third_costs(*pair[n]), deadline),
                      reach)
    path = np.sort(np.hstack([pair, third.supports]), axis=1)
    full = third.frame_costs
    for _ in range(THREE_FORCE_SWEEPS):
        moved = False
        for k in range(3):  # one force's path given the other two
            deadline.check()
            rest = np.delete(path, k, axis=1)
            third_given = _per_frame(
                frames, lambda n, f, rest=rest: f.third_costs(*rest[n]), deadline)
            p = best_path(third_given, reach)
            if p.cost < float(np.sum(full)) - 1e-9:
                path = np.sort(np.hstack([rest, p.supports]), axis=1)
                full, moved = p.frame_costs, True
        for k in range(3):  # two forces' paths given the third: they move together
            deadline.check()
            keep = path[:, k]
            pairs_given = _per_frame(
                frames, lambda n, f, keep=keep: f.pair_costs_given(int(keep[n])), deadline)
            p = best_path(pairs_given, reach)
            if p.cost < float(np.sum(full)) - 1e-9:
                path = np.sort(np.hstack([keep[:, None], p.supports]), axis=1)
                full, moved = p.frame_costs, True
        if not moved:
            break
    if path.shape != (W, 3):
        raise RuntimeError(f"three-force path of shape {path.shape}, expected ({W}, 3)")
    return path, full


def _per_frame(frames: list[FrameData], cost, deadline: Deadline) -> list[np.ndarray]:
    """``cost(n, frame)`` of every window frame, the deadline checked between frames (a
    frame's pair costs given a third force are an enumeration over all pairs)."""
    out = []
    for n, f in enumerate(frames):
        deadline.check()
        out.append(cost(n, f))
    return out


def _cost(fd: FrameData, support: np.ndarray, full: float, K: int) -> float:
    """``c_f`` of a sub-support of a frame's path support (``full``: the whole one's)."""
    if len(support) == K:
        return float(full)
    return fd.support_cost(tuple(int(i) for i in support))


def _without(fd: FrameData, support: np.ndarray, k: int) -> float:
    return fd.support_cost(tuple(int(i) for j, i in enumerate(support) if j != k))


def _trajectory(frames_f: np.ndarray, s: np.ndarray, w: np.ndarray, t: int,
                drift: float) -> tuple[float, float, float]:
    """Weighted straight-line fit ``s = a + b (f − t)``, ``|b| ≤ drift``: ``(a, var a,
    b)``.

    ``var a`` is scaled by the Birge ratio ``max(1, χ²/dof)`` of the fit: the frames'
    positions scatter more than their noise says when the errors are not independent
    from frame to frame (a smooth segmentation error, a model error that moves with the
    shape), and the pooled interval must not claim more than the scatter shows.

    The slope is always fitted (within the bound), not only when significant: weak
    contacts that advance would otherwise lose their motion.
    """
    x = frames_f - t
    if len(s) == 0 or np.sum(w) <= 0:
        return np.nan, np.inf, 0.0
    if len(s) < 3 or np.sum(w * x**2) <= 0:
        a = float(np.sum(w * s) / np.sum(w))
        return a, _birge(s - a, w, 1) / float(np.sum(w)), 0.0
    P = np.array([[np.sum(w), np.sum(w * x)], [np.sum(w * x), np.sum(w * x**2)]])
    a, b = np.linalg.solve(P, [np.sum(w * s), np.sum(w * x * s)])
    var = float(np.linalg.inv(P)[0, 0])
    if abs(b) > drift:  # the bound is active: the slope is known, the intercept free
        b = math.copysign(drift, b)
        a = float(np.sum(w * (s - b * x)) / np.sum(w))
        var = 1.0 / float(np.sum(w))
    return float(a), var * _birge(s - a - b * x, w, 2), float(b)


def _birge(residual: np.ndarray, w: np.ndarray, params: int) -> float:
    """``max(1, Σ w r² / (n − params))``; 1 when there is no degree of freedom left."""
    dof = len(residual) - params
    return max(1.0, float(np.sum(w * residual**2)) / dof) if dof > 0 else 1.0


@dataclass
class FrameAnswer:
    """A target frame's answer: its ``result`` (forces in increasing ``s``) and, per
    force in the same order, where the window places the same contact in the earlier
    frames of its span (``{frame index: s_mm}``: what the track linker associates by)."""

    result: Result
    earlier: list[dict[int, float]]


def _span_position(frames: list[FrameData], choice: WindowChoice, span: list, t: int,
                   tracking: Tracking, deadline: Deadline
                   ) -> tuple[float, float, float, MagnitudeTrack]:
    """One contact's position at frame index ``t`` from its span: the trajectory's
    intercept ``a``, the information (1/mm²) and offset (mm) of the prior that the
    span's other frames give it, and the span frames' own magnitudes."""
    drift = tracking.max_drift_mm_per_frame
    fr, s, w, forces, var = [], [], [], [], []
    for n, idx in span:
        deadline.check()
        other = frames[n]
        sup = _span_support(choice, n)
        pol = other.polished(sup)
        k = sup.index(idx)
        s_k = float(pol.s_mm[k])
        runaway = abs(s_k - other.grid[idx]) > POLISH_RUNAWAY_DRIFTS * drift \
            + POLISH_RUNAWAY_MM
        if runaway:
            s_k = float(other.grid[idx])
        fr.append(other.index)
        s.append(s_k)
        w.append(float(other.shift_information(sup)[k]))
        d = other.model.dim
        # The magnitude moved to where the trajectory puts the contact (below).
        forces.append(None if pol.x_mN is None else
                      (float(np.linalg.norm(pol.x_mN[k * d:(k + 1) * d])),
                       float(other.magnitude_slope(sup)[k])))
        # A runaway's magnitude belongs to the other contact it ran to.
        var.append(np.inf if runaway or pol.x_mN is None
                   else float(other.magnitude_variance(sup)[k]))
    fr_a, s_a, w_a = np.array(fr), np.array(s), np.array(w)
    a, _, b = _trajectory(fr_a, s_a, w_a, t, drift)
    rest = fr_a != t
    a_ex, var_ex, _ = _trajectory(fr_a[rest], s_a[rest], w_a[rest], t, drift)
    mag = [np.nan if f is None else max(0.0, f[0] + f[1] * (a + b * (n - t) - s_n))
           for f, n, s_n in zip(forces, fr, s, strict=True)]
    own = forces[int(np.flatnonzero(fr_a == t)[0])] if (fr_a == t).any() else None
    return (a, 0.0 if not np.isfinite(var_ex) else 1.0 / var_ex,
            0.0 if not np.isfinite(a_ex) else a_ex - a,
            MagnitudeTrack(fr_a, np.array(mag), np.array(var),
                           0.0 if own is None else own[1]))


def finish_frame(frames: list[FrameData], target: int, choice: WindowChoice,
                 tracking: Tracking, t0: float, deadline: Deadline = NO_DEADLINE
                 ) -> FrameAnswer:
    """The answer of ``frames[target]`` from its window's choice: each present contact
    positioned from its span (:func:`_span_position`), the frame's own constrained fit
    at those positions, intervals with the span's prior on the positions."""
    fd = frames[target]
    cs, model = fd.cs, fd.model
    earlier: list[dict[int, float]] = []
    pooled_by_force: list[bool] = []
    if choice.count == 0:
        result = no_force_result(model, t0)
    else:
        placed = [_span_position(frames, choice, span, fd.index, tracking, deadline)
                  for span in choice.spans]
        s_hat, prior_info, prior_off = (np.array([p[i] for p in placed]) for i in range(3))
        order = np.argsort(s_hat, kind="stable")  # the one order of the frame's forces
        s_hat = np.clip(s_hat[order], cs.search_range.lo_mm, cs.search_range.hi_mm)
        grid = fd.grid
        earlier = [{frames[n].index: float(grid[idx]) for n, idx in choice.spans[k]
                    if n < target} for k in order]
        deadline.check()
        pol = fd.polished(choice.support)
        fit = fit_support(model, s_hat, cs.friction, cs.sliding,
                          fd.problem.relinearize_iterations, pol.lin, intervals=False)
        prior = (prior_info[order] * fit.interval_inputs.sigma2_mm2, prior_off[order])
        result = result_from_fit(fit, model, "sequence", t0, cs, shift_prior=prior)
        result.constraint_violation = cs.violations(fit.s_mm, fit.forces_mN, fit.tangents)
        if tracking.pool_magnitudes:
            pooled_by_force = pool_magnitudes(result, [placed[k][3] for k in order],
                                              fd.index)
    result.method = "sequence"
    result.backend = "window-search"
    result.certificate = {
        "objective": "window cost: sum over the window's frames of the residual (σ² units) "
                     "of drift-bounded grid supports, friction relaxed, plus τ per contact "
                     "and κ per frame a contact is present",
        "proven": "exact for up to two forces that may appear and vanish (dynamic "
                  "programme over grid paths); three forces by block coordinate descent "
                  "from the best pair's path, not proven; their spans exact given the path",
        "window_frames": [frames[0].index, frames[-1].index],
        "causal": tracking.causal,
        "window_score_by_forces": {k: float(v) for k, v in choice.scores.items()},
        "count_penalty": fd.tau,
        "frames_pooled_by_force": [len(sp) for sp in choice.spans],
        "magnitudes_pooled_by_force": pooled_by_force,
        "grid_candidates": len(fd.grid),
    }
    result.warnings += fd.notes + fd.oriented.check(result) + output_notes(result)
    result.point_noise_mm = point_noise_mm(model)
    result.error_model = None if model.noise is None else model.noise.to_dict()
    result.point_order, result.point_order_source = fd.oriented.point_order, \
        fd.oriented.source
    if len(result.forces) != len(earlier):
        raise RuntimeError(f"{len(result.forces)} forces fitted for {len(earlier)} contacts")
    return FrameAnswer(result, earlier)


def _span_support(choice: WindowChoice, n: int) -> tuple[int, ...]:
    """The support present in window frame ``n`` among the target's forces."""
    return tuple(sorted(idx for sp in choice.spans for m, idx in sp if m == n))
