"""The calibration's entry point, :func:`calibrate`: check, fit, intervals, warnings.

``calibrate(problem)`` validates the frames (:meth:`CalibrationProblem.validate`), puts each
tip first (:func:`.fit.orient`), solves the profile to its fixed point (:func:`.fit.fixed_point`),
takes the parameters' covariance (:func:`.intervals.covariance`) and renders the profile as
the stiffness table a request's ``instrument`` takes, with a 95 % interval per row, and the
warnings that say where the frames cannot determine it.
"""

from __future__ import annotations

import time

import numpy as np

from rodforce.solver.calibrate.fit import FixedPoint, fixed_point, orient, rms_mm, soft_tip_fit
from rodforce.solver.calibrate.inputs import CalibrationProblem, ProfileSpec
from rodforce.solver.calibrate.intervals import Z95, Covariance, compliance_interval, covariance
from rodforce.solver.calibrate.profiles import C_MIN, ConstantProfile, SoftTipProfile
from rodforce.solver.calibrate.result import Calibration, CalibrationFit, FrameFit, ProfileResult
from rodforce.solver.calibrate.table import TableProfile
from rodforce.solver.model.count_rule import SIGMA_FLOOR_MM

STEP_MM = 1e-3
"""A sharp step is written as two rows this far apart."""
LOOSE_RATIO = 1.25
"""A row whose 95 % interval reaches beyond EI × or ÷ this is said to be loosely determined."""
POOR_FIT_RATIO = 3.0
"""A frame whose residual is this many times the noise seen in its points is flagged."""
CORRELATION_NOTE = 2.0
TIGHT_RADIUS_MM = 15.0
"""A calibration frame bent tighter than this radius (mm) gets a warning: over ~3 % strain
for a 0.035" wire, beyond the linear elastic range an EI describes."""
UNSEEN_TIP_MM = 10.0
"""With no load nearer the tip than this, a soft tip shorter than the first load is
invisible, and a soft-tip fit that finds none says so."""
"""A Newey–West widening above this is worth a warning (the residuals are smooth)."""


def calibrate(problem: CalibrationProblem) -> Calibration:
    """Find the bending stiffness profile of one wire from frames with known loads.

    Parameters
    ----------
    problem : CalibrationProblem
        Frames (centerlines in mm with loads of known position, mm from the tip, and
        force, mN), the anchor, the profile to find.

    Returns
    -------
    Calibration
        ``profile`` (EI table in N·mm² with 95 % intervals), ``fit`` (per frame),
        ``warnings``.

    Raises
    ------
    rodforce.errors.InputError
        Bad input; ``.field`` names it (``frames[1].loads[0].s_mm``).
    """
    t0 = time.perf_counter()
    problem.validate()
    systems, orders, sources, notes = orient(problem.frames, problem.anchor, problem.smoothing)
    lengths = [float(s.cl.length_mm) for s in systems]
    profile = make_profile(problem.profile, lengths)
    if isinstance(profile, SoftTipProfile):
        fp = soft_tip_fit(systems, profile, problem.relinearize_iterations)
    else:
        fp = fixed_point(systems, profile, problem.relinearize_iterations)
    cov = covariance(fp, profile)
    result, warnings = _profile_result(profile, fp, cov, max(lengths))
    fit = _fit(problem, fp, cov, orders, sources)
    warnings = notes + warnings + _fit_warnings(problem, fp, cov) + _tight_bends(profile, fp)
    return Calibration(result, fit, warnings, (time.perf_counter() - t0) * 1e3)


def make_profile(spec: ProfileSpec, lengths_mm: list[float]):
    """The profile object of ``spec`` for frames of these lengths (mm)."""
    if spec.kind == "soft_tip":
        return SoftTipProfile(spec, lengths_mm)
    if spec.kind == "table":
        return TableProfile(spec, lengths_mm)
    return ConstantProfile()


def _rows(profile, params: np.ndarray, length: float) -> np.ndarray:
    if profile.kind == "table":
        return profile.grid.copy()
    if profile.kind == "constant":
        return np.array([0.0, length])
    L, w = float(params[2]), profile.w
    inner = [L, L + STEP_MM] if w == 0 else list(L + w * np.linspace(0.0, 1.0, 5))
    return np.array([0.0, *[v for v in inner if 0 < v < length], length])


def _ei_interval(c: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """EI rows ``[lo, hi]`` (m, 2) from compliance intervals: ``hi`` NaN when the
    compliance interval reaches 0 (a rigid segment is not excluded)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ei_lo = np.where(hi > 0, 1.0 / hi, np.nan)
        ei_hi = np.where(lo > 0, 1.0 / lo, np.nan)
    ei_lo[~np.isfinite(hi)] = np.nan
    return np.stack([ei_lo, ei_hi], 1)


def _profile_result(profile, fp: FixedPoint, cov: Covariance, length: float
                    ) -> tuple[ProfileResult, list[str]]:
    est = fp.estimate
    params = est.params.copy()
    warnings: list[str] = []
    tip_seen = not (profile.kind == "soft_tip" and not est.informed[0])
    if not tip_seen:
        params[0] = params[1]  # the tip's compliance is unseen: report the body's there
    s_rows = _rows(profile, params, length)
    if not tip_seen:
        s_rows = np.array([0.0, length])
    c, grad = profile.compliance(s_rows, params)
    lo, hi = compliance_interval(c, grad, cov)
    if profile.kind == "table":
        unseen = ~est.informed
        lo[unseen], hi[unseen] = np.nan, np.nan
    ei = 1.0 / np.maximum(c, C_MIN)
    ci = _ei_interval(c, lo, hi)
    res = ProfileResult(profile.kind, np.stack([s_rows, ei], 1),
                        np.column_stack([s_rows, ci]))
    loads = np.concatenate([s.s_loads for s in fp.systems])
    first = float(loads.min())
    if profile.kind == "table" and not est.informed[0]:
        top = float(profile.grid[int(np.argmax(est.informed)) - 1])
        warnings.append(f"profile: no frame has a load distal to s = {first:.1f} mm, so EI "
                        f"from the tip to {top:.1f} mm cannot be found (its ci95 is null "
                        "there; the table repeats the nearest value found): apply a load "
                        "nearer the tip to calibrate it")
    if profile.kind == "soft_tip":
        warnings += _soft_tip(res, profile, fp, cov, tip_seen, first)
    warnings += _determination(res, profile.kind)
    return res, warnings


def _soft_tip(res: ProfileResult, profile: SoftTipProfile, fp: FixedPoint, cov: Covariance,
              tip_seen: bool, first_load: float) -> list[str]:
    """Fill the soft tip's fields and intervals (profile likelihood over the tip length,
    :func:`_profile_sets`); the warnings."""
    est = fp.estimate
    ct, cb, L = est.params
    res.transition_mm = profile.w
    (t_lo, t_hi), (b_lo, b_hi), L_ci = _profile_sets(profile, fp, cov)
    res.body_Nmm2 = 1.0 / max(cb, C_MIN)
    res.body_ci95_Nmm2 = tuple(_ei_interval(np.array([cb]), np.array([b_lo]),
                                            np.array([b_hi]))[0])
    s, lo_hi = res.bending_stiffness_Nmm2[:, 0], res.ci95_Nmm2
    body = (s >= L + profile.w + STEP_MM / 2) | (not tip_seen)
    lo_hi[body, 1:] = _ei_interval(np.full(body.sum(), cb), np.full(body.sum(), b_lo),
                                   np.full(body.sum(), b_hi))
    if not tip_seen:
        return [f"profile: no frame has a load distal to s = {first_load:.1f} mm, so the soft "
                "tip (if any) is not loaded and its length and EI cannot be found "
                "(tip_Nmm2 and tip_length_mm are null; the table gives the body's EI "
                "throughout): load the wire within its soft tip"]
    tip = s <= L + STEP_MM / 2
    lo_hi[tip, 1:] = _ei_interval(np.full(tip.sum(), ct), np.full(tip.sum(), t_lo),
                                  np.full(tip.sum(), t_hi))
    res.tip_length_mm = float(L)
    res.tip_Nmm2 = 1.0 / max(ct, C_MIN)
    res.tip_ci95_Nmm2 = tuple(_ei_interval(np.array([ct]), np.array([t_lo]),
                                           np.array([t_hi]))[0])
    res.tip_length_ci95_mm = L_ci
    warnings = []
    if t_lo <= b_hi and b_lo <= t_hi:
        unseen = (f"; no frame has a load distal to s = {first_load:.1f} mm, so a soft tip "
                  "shorter than that would not show: load the wire nearer its tip"
                  if first_load > UNSEEN_TIP_MM else "")
        warnings.append("profile: the tip's EI and the body's agree within their 95 % "
                        "intervals: these frames show no soft tip (tip_length_mm means "
                        f"nothing; a constant profile describes them){unseen}")
    lo, hi = profile.range
    if min(L - lo, hi - L) < 1.0:
        warnings.append(f"profile: the tip length found ({L:.1f} mm) is at an end of the "
                        f"searched range {lo:g}–{hi:g} mm: widen profile.tip_length_range_mm")
    return warnings


def _profile_sets(profile: SoftTipProfile, fp: FixedPoint, cov: Covariance):
    """95 % intervals of ``c_tip``, ``c_body`` ((N·mm²)⁻¹) and ``L`` (mm) from the profile
    likelihood over the tip length.

    At each ``L`` of a 0.25 mm grid: the residual ``rss(L)`` with both compliances at
    their best, and their variances given ``L``; a compliance value is in the set when
    ``rss(L) + (c − ĉ(L))²/v(L)`` stays within ``χ²₁(0.95) s² f`` of the minimum for
    some ``L`` (``s²`` the Birge ratio, ``f`` the parameter's widening for the tip's
    slide and correlated residuals, :meth:`Covariance.inflation`); hulled with the delta
    method's interval. The delta method alone misses how ``c_tip`` trades against ``L``
    (on a weak tip it missed the truth by 10 %).
    """
    cur = profile.curve(fp.states)
    est = fp.estimate
    L = float(est.params[2])
    rss_hat = float(profile.residual_at(fp.states, L))
    rss_min = min(float(cur["rss"].min()), rss_hat)
    f = cov.inflation()
    sd = cov.sd()
    out = []
    for j in (0, 1):
        thr = rss_min + Z95**2 * cov.birge * f[j]
        ok = (cur["rss"] <= thr) & np.isfinite(cur["var"][:, j])
        half = np.sqrt(np.maximum(thr - cur["rss"], 0.0) * np.where(ok, cur["var"][:, j], 0.0))
        c = cur["theta"][:, j]
        c_hat = float(est.theta[j])
        sdj = float(sd[j]) if np.isfinite(sd[j]) else 0.0
        lo = min(float(np.min((c - half)[ok])) if ok.any() else c_hat, c_hat - Z95 * sdj)
        hi = max(float(np.max((c + half)[ok])) if ok.any() else c_hat, c_hat + Z95 * sdj)
        out.append((lo, hi))
    thr = rss_min + Z95**2 * cov.birge * f[2]
    inside = cur["L_mm"][cur["rss"] <= thr]
    searched = est.info.get("searched")
    if searched is not None:  # lengths whose own fixed point was solved
        Ls, rss_s, _ = searched
        inside = np.concatenate([inside, Ls[rss_s - rss_s.min() <= Z95**2 * cov.birge * f[2]]])
    step = float(cur["L_mm"][1] - cur["L_mm"][0]) if len(cur["L_mm"]) > 1 else 0.0
    lo = min(float(inside.min()) - step, L) if len(inside) else L
    hi = max(float(inside.max()) + step, L) if len(inside) else L
    return out[0], out[1], (max(lo, 0.0), hi)


def _determination(res: ProfileResult, kind: str) -> list[str]:
    """Warnings for rows the data bound only from below, or only loosely."""
    s, ei = res.bending_stiffness_Nmm2.T
    lo, hi = res.ci95_Nmm2[:, 1], res.ci95_Nmm2[:, 2]
    out = []
    rigid = np.isfinite(lo) & ~np.isfinite(hi)
    if np.any(rigid):
        out.append(f"profile: the frames bend the wire too little at s = {_span(s[rigid])} mm "
                   "to tell its EI from a rigid one (ci95's upper end is null): use larger "
                   "loads, or loads distal to that part")
    loose = np.isfinite(lo) & np.isfinite(hi) & ((hi > LOOSE_RATIO * ei) | (lo < ei / LOOSE_RATIO))
    if np.any(loose):
        j = int(np.flatnonzero(loose)[0])
        out.append(f"profile: EI at s = {_span(s[loose])} mm is determined only loosely (e.g. "
                   f"{lo[j]:.0f}–{hi[j]:.0f} N·mm² at {s[j]:.1f} mm, 95 %): more frames or "
                   "larger loads there would narrow it")
    return out


def _span(s: np.ndarray) -> str:
    return f"{s.min():.1f}" if s.min() == s.max() else f"{s.min():.1f}–{s.max():.1f}"


def _fit(problem, fp: FixedPoint, cov: Covariance, orders, sources) -> CalibrationFit:
    frames = []
    for i, (s, p, r, sg) in enumerate(zip(fp.systems, fp.fitted, fp.residuals, fp.noise,
                                          strict=True)):
        d = np.linalg.norm(r.reshape(-1, s.dim), axis=1)
        pos = np.stack([np.interp(s.s_loads, s.s, p[:, j]) for j in range(s.dim)], 1)
        frames.append(FrameFit(
            index=i, id=problem.frames[i].id, point_order=orders[i],
            point_order_source=sources[i], rms_residual_mm=rms_mm(r, s.dim),
            max_residual_mm=float(d.max()), noise_sigma_mm=sg,
            point_noise_mm=max(float(s.cl.noise_sigma_mm), SIGMA_FLOOR_MM),
            fitted_points_mm=p, s_nodes_mm=s.s.copy(), loads_s_mm=s.s_loads.copy(),
            load_positions_mm=pos))
    allr = np.concatenate(fp.residuals)
    dim = fp.systems[0].dim
    finite = cov.correlation[np.isfinite(cov.correlation)]
    return CalibrationFit(frames, rms_mm(allr, dim),
                          float(np.sqrt(np.mean(np.square(fp.noise)))), cov.birge,
                          float(finite.max()) if len(finite) else 1.0, fp.iterations,
                          fp.converged)


def _tight_bends(profile, fp: FixedPoint) -> list[str]:
    """A warning naming the frames the model bends tighter than :data:`TIGHT_RADIUS_MM`."""
    tight = []
    for i, (st, s) in enumerate(zip(fp.states, fp.systems, strict=True)):
        c = profile.basis(s.s, fp.estimate) @ fp.estimate.theta
        kappa = c * np.linalg.norm(st.bend, axis=1)  # |p''| of the model, 1/mm
        j = int(np.argmax(kappa))
        if kappa[j] > 1.0 / TIGHT_RADIUS_MM:
            tight.append(f"frames[{i}] (radius {1 / kappa[j]:.0f} mm at s = {s.s[j]:.0f} mm)")
    if not tight:
        return []
    return [f"fit: {', '.join(tight)} bent tighter than a {TIGHT_RADIUS_MM:g} mm radius: over "
            "~3 % strain for a 0.035\" wire, beyond the linear elastic range a stiffness "
            "describes (a nitinol wire softens there): use smaller loads"]


def _fit_warnings(problem, fp: FixedPoint, cov: Covariance) -> list[str]:
    out = []
    for i, (s, sg) in enumerate(zip(fp.systems, fp.noise, strict=True)):
        noise = max(float(s.cl.noise_sigma_mm), SIGMA_FLOOR_MM)
        if len(s.s_loads) == 0:
            out.append(f"frames[{i}]: no load, so it does not inform the stiffness (the wire "
                       "is taken as straight at rest)")
        elif sg > POOR_FIT_RATIO * noise:
            out.append(f"frames[{i}]: the residual per coordinate ({sg:.3g} mm) is "
                       f"{sg / noise:.1f} times the noise seen in its points ({noise:.3g} mm): "
                       f"the loads given do not explain this frame's shape (a load missing "
                       "or misplaced, a force in another frame or unit, the wire touching "
                       f"something): check frames[{i}].loads")
    if not fp.converged:
        out.append(f"fit: the re-linearization stopped after {fp.iterations} iterations "
                   "before the profile settled; treat it with caution")
    finite = cov.correlation[np.isfinite(cov.correlation)]
    if len(finite) and finite.max() > CORRELATION_NOTE:
        out.append(f"fit: the residuals are correlated along the wire (smooth segmentation "
                   f"error?): the intervals are widened by up to {np.sqrt(finite.max()):.1f}× "
                   "for it")
    return out
