"""The calibration's fixed point: solve the profile, rebuild the model on its shape, repeat.

On each frame's current shape the bending vectors ``b_f`` are known from the loads, the
profile's bounded least squares (:mod:`.profiles`) gives ``θ``, and each frame's model
shape ``p_f = N_f ν_f + X_f θ`` (anchor terms fitted to the data), plus its residual
smoothed over 20 mm (:func:`linearization_target`), becomes the next linearization, with
its own arclength (:meth:`.frames.FrameSystem.with_arclength`), until
the parameters stop moving. Frames are weighted by ``1/σ_f``, the model-free noise seen in
their points (at least the resolution floor of 0.01 mm; weights from each frame's own
residual let a frame the iteration ran away with weigh nothing). A step that makes the
fit worse is taken back and halved; when the parameters start to step back and forth,
the shape updates are halved (:data:`DAMPED`).
The soft tip's length is searched outside the fixed point (:func:`soft_tip_fit`).
``centerline.order: auto`` is decided per frame by fitting both orientations.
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
    golden_min,
)
from rodforce.solver.model.count_rule import SIGMA_FLOOR_MM
from rodforce.solver.model.preprocess import smooth
from rodforce.solver.problem import Anchor, Smoothing

PARAM_RTOL = 1e-7
"""Convergence: no compliance parameter moves by more than this relative amount..."""
L_TOL_MM = 1e-3
"""...and the tip length by no more than this (mm)."""
RESIDUAL_WINDOW_MM = 20.0
"""Window (mm) of the residual's smoothing in :func:`linearization_target`."""
SEARCH_MM = 2.0
"""Half-width of the tip length's search bracket around its first guess (mm)."""
SEARCH_TOL_MM = 0.02
MAX_SHIFTS = 20
MERIT_GROWTH = 1.25
"""A re-linearization whose weighted residual exceeds the best so far by this factor is
taken back (the residual of a good fixed point moves by a few per cent)."""
MIN_STEP = 1.0 / 64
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
        Each frame's weight ``1/σ_f`` (mm): the noise seen in its points.
    noise : list of float
        Each frame's residual per coordinate (mm), at least the floor.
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
    noise: list[float] | None = None

    def next_systems(self) -> tuple[list[FrameSystem], list]:
        """The frames and linearizations of the next step: a warm start."""
        return _toward(self, 1.0)


def frame_sigma(system: FrameSystem, residual: np.ndarray, n_params: float) -> float:
    """The noise per coordinate (mm) a frame's residual shows, at least the floor."""
    dof = max(system.rows - system.n_nuisance - n_params, 1.0)
    return max(float(np.sqrt(residual @ residual / dof)), SIGMA_FLOOR_MM)


def fixed_point(systems: list[FrameSystem], profile, iterations: int = 30,
                start: list | None = None, sigmas: list[float] | None = None) -> FixedPoint:
    """Solve ``profile`` on every frame, re-linearized to a fixed point (module docstring).

    ``start``: linearizations to begin from (default the smoothed curves); ``sigmas``:
    each frame's weight ``1/σ_f`` (mm; default :func:`point_noise`).

    A re-linearization whose fit is worse than the best so far by :data:`MERIT_GROWTH`
    is taken back and the step toward the model's shapes halved (down to
    :data:`MIN_STEP`); once the parameters step back and forth, steps stay at most
    :data:`DAMPED`.
    """
    if sigmas is None:
        sigmas = point_noise(systems)
    lins = start or [s.model.first_linearization() for s in systems]
    acc: FixedPoint | None = None
    best = np.inf
    last_step: np.ndarray | None = None
    alpha, cap = 1.0, 1.0
    it = 0
    for it in range(1, max(iterations, 1) + 1):
        fp = _solve(systems, lins, sigmas, profile, None if acc is None else acc.estimate, it)
        merit = weighted_rss(fp, sigmas)
        if acc is not None and merit > MERIT_GROWTH * best:
            # The shapes moved the fit away from the data (a strongly bent soft wire: the
            # plain map ran off to a rigid body): go back, take half the step.
            alpha /= 2
            if alpha < MIN_STEP:
                break
            systems, lins = _toward(acc, alpha)
            continue
        fp.converged = acc is not None and _settled(acc.estimate, fp.estimate)
        if acc is not None:
            step = fp.estimate.params - acc.estimate.params
            if last_step is not None and np.nansum(step * last_step) < 0:
                cap = DAMPED  # the parameters turned back: the map overshoots
            last_step = step
        acc, best = fp, min(best, merit)
        if fp.converged or it == iterations:
            break
        alpha = min(cap, 2 * alpha)
        systems, lins = _toward(acc, alpha)
    acc.iterations = it
    share = len(acc.estimate.params) / len(acc.systems)
    acc.noise = [frame_sigma(s, r, share) for s, r in zip(acc.systems, acc.residuals,
                                                          strict=True)]
    return acc


def point_noise(systems: list[FrameSystem]) -> list[float]:
    """Each frame's model-free point noise (mm), at least the resolution floor: the
    frames' weights ``1/σ_f``."""
    return [max(float(s.cl.noise_sigma_mm), SIGMA_FLOOR_MM) for s in systems]


def _solve(systems, lins, sigmas, profile, prev, it) -> FixedPoint:
    states = []
    for s, lin, sg in zip(systems, lins, sigmas, strict=True):
        y, off = s.data(lin)
        states.append(FrameState(s, lin, s.bending(lin), y, off, 1.0 / sg))
    est = profile.solve(states, prev)
    fitted = [s.predict(X, est.theta, st.off) for s, X, st in
              zip(systems, est.designs, states, strict=True)]
    residuals = [s.model.y - p.reshape(-1) for s, p in zip(systems, fitted, strict=True)]
    return FixedPoint(list(systems), states, est, fitted, residuals, list(sigmas), it, False)


def linearization_target(system: FrameSystem, fitted: np.ndarray) -> np.ndarray:
    """The shape (n, d) the next linearization is built on: the model's shape plus its
    residual smoothed over :data:`RESIDUAL_WINDOW_MM`, ``p + S(y − p)``.

    The model's own shape is free of noise, but along a mode that reproduces itself
    through the loads' moment arms (two opposed dead loads on a soft wire) it drifts away
    from the data: the fit's residual grew 0.106 → 0.135 mm per coordinate over the
    iterations and the estimate scattered 6× more than at this shape (0.35 % against
    0.058 %, 20 noise draws). The smoothed residual pins the shape to the data on the
    scale of the bends and passes little noise (≈ σ √(4/W) per coordinate).
    """
    r = system.model.y.reshape(system.n, system.dim) - fitted
    return fitted + smooth(r, Smoothing(window_mm=RESIDUAL_WINDOW_MM))


def _toward(fp: FixedPoint, alpha: float) -> tuple[list[FrameSystem], list]:
    """Frames and linearizations a step ``alpha`` from ``fp``'s toward its next
    linearization shapes (:func:`linearization_target`)."""
    shapes = [st.lin.points + alpha * (linearization_target(s, p) - st.lin.points)
              for st, s, p in zip(fp.states, fp.systems, fp.fitted, strict=True)]
    systems = [s.with_arclength(p) for s, p in zip(fp.systems, shapes, strict=True)]
    return systems, [s.model.relinearize(p) for s, p in zip(systems, shapes, strict=True)]


def weighted_rss(fp: FixedPoint, sigmas: list[float]) -> float:
    """``Σ_f ‖r_f‖² / σ_f²`` of a fixed point's residuals for the given noises (mm)."""
    return float(sum(r @ r / sg**2 for r, sg in zip(fp.residuals, sigmas, strict=True)))


def soft_tip_fit(systems: list[FrameSystem], profile: SoftTipProfile,
                 iterations: int = 30) -> FixedPoint:
    """The soft tip: its length by the profile likelihood with the whole fit inside.

    A length's residual is taken at its own fixed point (the compliances solved and the
    model re-linearized with the length held), every frame weighted by its points' noise,
    so that lengths compare on one scale. The first guess is
    the best length on the smoothed curves (a 0.5 mm grid over the range); golden-section
    search within ±2 mm of it (the bracket moved while the best lies at its edge), to
    0.02 mm. Searching the length on each linearization instead let length and shape
    follow each other: on simulated soft tips it drifted 3 mm over 30 re-linearizations.
    """
    first = [s.model.first_linearization() for s in systems]
    sig0 = point_noise(systems)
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
        L = golden_min(f, a, b, SEARCH_TOL_MM)
        if L - a < 2 * SEARCH_TOL_MM and a > lo_r:
            a, b = max(lo_r, a - SEARCH_MM), a + SEARCH_TOL_MM
        elif b - L < 2 * SEARCH_TOL_MM and b < hi_r:
            a, b = b - SEARCH_TOL_MM, min(hi_r, b + SEARCH_MM)
        else:
            break
    if f(L) > tried[L0]:
        L = L0
    fp = fixed_point(warm[0], profile.at(L), iterations, start=warm[1], sigmas=sig)
    fp.estimate.info["searched"] = (np.array(sorted(tried)),
                                    np.array([tried[k] for k in sorted(tried)]), sig)
    return fp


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
