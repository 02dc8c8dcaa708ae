"""The calibration's fixed point: solve the profile, rebuild the model on its shape, repeat.

On each frame's current shape the bending vectors ``b_f`` are known from the loads, the
profile's bounded least squares (:mod:`.profiles`) gives ``θ``, and each frame's model
shape ``p_f = N_f ν_f + X_f θ`` (anchor terms fitted to the data) becomes the next
linearization, with its own arclength (:meth:`.frames.FrameSystem.with_arclength`), until
the parameters stop moving. Frames are weighted by ``1/σ_f``, the noise of their own
residual (at least the resolution floor of 0.01 mm): a frame that the model fits worse
counts less. When the parameters start to step back and forth, the shape updates are
halved (:data:`DAMPED`). The soft tip's length is searched outside the fixed point
(:func:`soft_tip_fit`). ``centerline.order: auto`` is decided per frame by fitting both
orientations.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from rodforce.solver.calibrate.frames import FrameSystem, frame_system
from rodforce.solver.calibrate.inputs import CalibrationFrame
from rodforce.solver.calibrate.profiles import (
    ConstantProfile,
    Estimate,
    FrameState,
    SoftTipProfile,
)
from rodforce.solver.model.count_rule import SIGMA_FLOOR_MM
from rodforce.solver.problem import Anchor, Smoothing

PARAM_RTOL = 1e-7
"""Convergence: no compliance parameter moves by more than this relative amount..."""
L_TOL_MM = 1e-3
"""...and the tip length by no more than this (mm)."""
SEARCH_MM = 2.0
"""Half-width of the tip length's search bracket around its first guess (mm)."""
SEARCH_TOL_MM = 0.02
MAX_SHIFTS = 20
MISFIT_RATIO = 10.0
"""A frame whose residual per coordinate exceeds this many times its points' noise is not
re-linearized on its model shape."""
DAMPED = 0.5
"""Once the parameters step back and forth, each new linearization goes this far from the
last toward the model's shape (on soft, strongly bent wires the plain fixed-point map
overshoots: steps alternated in sign and shrank by only ~0.9 per iteration)."""
ORDER_ITERATIONS = 4
"""Re-linearizations of each orientation's one-frame fit when ``order`` is ``auto``."""
ORDER_RMS_RATIO = 1.5
"""The orientation whose RMS residual is this many times the other's is wrong (as for
estimation, :data:`rodforce.solver.methods.input_checks.ORDER_RMS_RATIO`)."""


@dataclass
class FixedPoint:
    """The converged fit.

    Attributes
    ----------
    systems : list of FrameSystem
        The frames with their final arclengths.
    states : list of FrameState
        The final linearization of each frame (the one ``estimate`` was solved on).
    estimate : Estimate
    fitted : list of ndarray, each (n, d)
        Each frame's model shape (mm).
    residuals : list of ndarray, each (n*d,)
        Measured minus model positions (mm).
    sigmas : list of float
        Each frame's noise per coordinate from its residual (mm), at least the floor.
    iterations : int
    converged : bool
    """

    systems: list[FrameSystem]
    states: list[FrameState]
    estimate: Estimate
    fitted: list[np.ndarray]
    residuals: list[np.ndarray]
    sigmas: list[float]
    iterations: int
    converged: bool

    def next_systems(self) -> tuple[list[FrameSystem], list]:
        """The frames and linearizations on the fitted shapes: a warm start."""
        systems = [s.with_arclength(p) for s, p in zip(self.systems, self.fitted, strict=True)]
        return systems, [s.model.relinearize(p) for s, p in zip(systems, self.fitted,
                                                                strict=True)]


def frame_sigma(system: FrameSystem, residual: np.ndarray, n_params: float) -> float:
    """The noise per coordinate (mm) a frame's residual shows, at least the floor."""
    dof = max(system.rows - system.n_nuisance - n_params, 1.0)
    return max(float(np.sqrt(residual @ residual / dof)), SIGMA_FLOOR_MM)


def fixed_point(systems: list[FrameSystem], profile, iterations: int = 30,
                start: list | None = None, sigmas: list[float] | None = None) -> FixedPoint:
    """Solve ``profile`` on every frame, re-linearized to a fixed point (module docstring).

    ``start``: linearizations to begin from (default the smoothed curves); ``sigmas``:
    hold each frame's noise at these (mm) instead of updating it from the residuals.
    """
    held = sigmas is not None
    if sigmas is None:
        sigmas = [max(s.cl.noise_sigma_mm, SIGMA_FLOOR_MM) for s in systems]
    lins = start or [s.model.first_linearization() for s in systems]
    prev: Estimate | None = None
    last_step: np.ndarray | None = None
    alpha = 1.0
    converged = False
    it = 0
    for it in range(1, max(iterations, 1) + 1):
        states = []
        for s, lin, sg in zip(systems, lins, sigmas, strict=True):
            y, off = s.data(lin)
            states.append(FrameState(s, lin, s.bending(lin), y, off, 1.0 / sg))
        est = profile.solve(states, prev)
        fitted = [s.predict(X, est.theta, st.off) for s, X, st in
                  zip(systems, est.designs, states, strict=True)]
        residuals = [s.model.y - p.reshape(-1) for s, p in zip(systems, fitted, strict=True)]
        if not held:
            share = len(est.params) / len(systems)
            sigmas = [frame_sigma(s, r, share) for s, r in zip(systems, residuals, strict=True)]
        converged = prev is not None and _settled(prev, est)
        if converged or it == iterations:
            break
        step = est.params - prev.params if prev is not None else None
        if step is not None and last_step is not None and np.nansum(step * last_step) < 0:
            alpha = DAMPED  # the parameters turned back: the map overshoots, halve its steps
        last_step = step
        shapes = [lin.points + alpha * (p - lin.points) for lin, p in
                  zip(lins, fitted, strict=True)]
        # A frame the profile cannot fit (a wrong load, or a profile of the wrong kind)
        # stays linearized on its smoothed points: its model shape is no better guess of
        # the true one, and re-linearizing on it diverged (a 247 mm residual).
        far = [_misfit(s, r) for s, r in zip(systems, residuals, strict=True)]
        systems = [s if bad else s.with_arclength(p)
                   for s, p, bad in zip(systems, shapes, far, strict=True)]
        lins = [s.model.first_linearization() if bad else s.model.relinearize(p)
                for s, p, bad in zip(systems, shapes, far, strict=True)]
        prev = est
    return FixedPoint(systems, states, est, fitted, residuals, sigmas, it, converged)


def _misfit(system: FrameSystem, residual: np.ndarray) -> bool:
    """Whether a frame's residual is beyond :data:`MISFIT_RATIO` times its points' noise."""
    noise = max(float(system.cl.noise_sigma_mm), SIGMA_FLOOR_MM)
    return float(np.sqrt(np.mean(residual**2))) > MISFIT_RATIO * noise


def weighted_rss(fp: FixedPoint, sigmas: list[float]) -> float:
    """``Σ_f ‖r_f‖² / σ_f²`` of a fixed point's residuals for the given noises (mm)."""
    return float(sum(r @ r / sg**2 for r, sg in zip(fp.residuals, sigmas, strict=True)))


def soft_tip_fit(systems: list[FrameSystem], profile: SoftTipProfile,
                 iterations: int = 30) -> FixedPoint:
    """The soft tip: its length by the profile likelihood with the whole fit inside.

    A length's residual is taken at its own fixed point (the compliances solved and the
    model re-linearized with the length held), with every frame's noise held at that of
    the fit at the first guess, so that lengths compare on one scale. The first guess is
    the best length on the smoothed curves (a 0.5 mm grid over the range); golden-section
    search within ±2 mm of it (the bracket moved while the best lies at its edge), to
    0.02 mm. Searching the length on each linearization instead let length and shape
    follow each other: on simulated soft tips it drifted 3 mm over 30 re-linearizations.
    """
    first = [s.model.first_linearization() for s in systems]
    sig0 = [max(s.cl.noise_sigma_mm, SIGMA_FLOOR_MM) for s in systems]
    states = []
    for s, lin, sg in zip(systems, first, sig0, strict=True):
        y, off = s.data(lin)
        states.append(FrameState(s, lin, s.bending(lin), y, off, 1.0 / sg))
    L0 = profile.search(states)
    base = fixed_point(systems, profile.at(L0), iterations)
    sig = base.sigmas
    warm = base.next_systems()
    tried: dict[float, float] = {L0: weighted_rss(base, sig)}

    def f(L: float) -> float:
        L = float(np.clip(L, *profile.range))
        if L not in tried:
            fp = fixed_point(warm[0], profile.at(L), iterations, start=warm[1], sigmas=sig)
            tried[L] = weighted_rss(fp, sig)
        return tried[L]

    lo_r, hi_r = profile.range
    a, b = max(lo_r, L0 - SEARCH_MM), min(hi_r, L0 + SEARCH_MM)
    L = L0
    for _ in range(MAX_SHIFTS):
        L = _golden_min(f, a, b, SEARCH_TOL_MM)
        if L - a < 2 * SEARCH_TOL_MM and a > lo_r:
            a, b = max(lo_r, a - SEARCH_MM), a + SEARCH_TOL_MM
        elif b - L < 2 * SEARCH_TOL_MM and b < hi_r:
            a, b = b - SEARCH_TOL_MM, min(hi_r, b + SEARCH_MM)
        else:
            break
    if f(L) > tried[L0]:
        L = L0
    fp = fixed_point(warm[0], profile.at(L), iterations, start=warm[1])
    fp.estimate.info["searched"] = (np.array(sorted(tried)),
                                    np.array([tried[k] for k in sorted(tried)]), sig)
    return fp


def _golden_min(f, a: float, b: float, tol: float) -> float:
    """Minimizer of ``f`` on [a, b] by golden-section search to ``tol`` (mm)."""
    r = (np.sqrt(5.0) - 1) / 2
    c, d = b - r * (b - a), a + r * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - r * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + r * (b - a)
            fd = f(d)
    return c if fc < fd else d


def _settled(a: Estimate, b: Estimate) -> bool:
    ta, tb = a.theta, b.theta
    ok = np.isfinite(ta) & np.isfinite(tb)
    rel = np.abs(ta[ok] - tb[ok]) / np.maximum(np.abs(tb[ok]), 1e-300)
    dL = abs(a.info.get("L_mm", 0.0) - b.info.get("L_mm", 0.0))
    return bool(np.all(rel <= PARAM_RTOL) and dL <= L_TOL_MM)


def rms_mm(residual: np.ndarray, dim: int) -> float:
    """RMS distance (mm) of the points from the model shape."""
    d = np.linalg.norm(residual.reshape(-1, dim), axis=1)
    return float(np.sqrt(np.mean(d**2)))


def orient(frames: tuple[CalibrationFrame, ...], anchor: Anchor, smoothing: Smoothing
           ) -> tuple[list[FrameSystem], list[str], list[str], list[str]]:
    """A :class:`FrameSystem` per frame, tip first, and what decided each orientation.

    ``order`` given: obeyed. ``auto``: a frame with loads is fitted alone (constant EI,
    :data:`ORDER_ITERATIONS` re-linearizations) both ways and read the other way round
    when that fits :data:`ORDER_RMS_RATIO` times better; an unloaded frame is taken as
    sent (a straight wire reads the same both ways).

    Returns
    -------
    systems, orders, sources, notes
        Orders ``tip_to_base`` / ``base_to_tip`` as the points were read, sources
        ``request`` / ``data``, warnings.
    """
    systems, orders, sources, notes = [], [], [], []
    for i, fr in enumerate(frames):
        pts = np.asarray(fr.points_mm, dtype=float)
        pre = f"frames[{i}]"
        if fr.order != "auto":
            order = fr.order
            tip_first = pts[::-1] if order == "base_to_tip" else pts
            systems.append(frame_system(tip_first, fr, anchor, smoothing, pre))
            orders.append(order)
            sources.append("request")
            continue
        given = frame_system(pts, fr, anchor, smoothing, pre)
        chosen, order = given, "tip_to_base"
        if len(fr.loads):
            try:
                other = frame_system(pts[::-1], replace(fr, order="tip_to_base"), anchor,
                                     smoothing, pre)
            except ValueError:
                other = None  # a load off the reversed wire: it cannot be read that way
            if other is not None:
                rms_given, rms_other = (_one_frame_rms(s) for s in (given, other))
                if rms_given > ORDER_RMS_RATIO * rms_other:
                    chosen, order = other, "base_to_tip"
                    notes.append(f"{pre}.centerline.order: the points were read from the last "
                                 f"(the loads fit {rms_given / rms_other:.1f} times better that "
                                 "way); set centerline.order to be sure")
        systems.append(chosen)
        orders.append(order)
        sources.append("data")
    return systems, orders, sources, notes


def _one_frame_rms(system: FrameSystem) -> float:
    fp = fixed_point([system], ConstantProfile(), ORDER_ITERATIONS)
    return rms_mm(fp.residuals[0], system.dim)
