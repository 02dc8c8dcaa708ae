"""Method ``sequence``: a contact's magnitude pooled along its span, as its position is.

The window search gives each contact present at the target frame ``t`` a span of frames
(:mod:`rodforce.solver.methods.sequence`) and a trajectory ``s(f) = a + b (f − t)``. Each
span frame ``n`` has its own estimate of the contact's force, moved to the trajectory's
position to first order: ``m_n = |F̂_n| + (∂|F̂_n|/∂s) (s(f_n) − ŝ_n)`` (mN; ``ŝ_n`` the
frame's own polished position, the slope
:meth:`~rodforce.solver.methods.sequence_frames.FrameData.magnitude_slope`), with a
variance ``v_n`` (mN²) at that fixed position
(:meth:`~rodforce.solver.methods.sequence_frames.FrameData.magnitude_variance`); frame
``t`` contributes its own fit at ``a``. The error of a centerline is drawn afresh each
frame while a contact persists, so the span frames are independent measurements of one
slowly changing magnitude. Like the position, the magnitude follows a straight line in
time over the span, fitted by weighted least squares with weights ``1 / v_n``:

    m_n = A + B (f_n − t) + e_n,   Var e_n = φ v_n,

and frame ``t``'s magnitude is the intercept ``A``. The scale φ is estimated from the
fit's own scatter, ``φ̂ = Σ (m_n − Â − B̂ x_n)² / v_n / (n − 2)``: at a fixed position a
frame's magnitude scatters far more than ``v_n`` says (the shape is linearized around the
noisy measured centerline, and the first-order move), and only the relative weights are
taken from ``v_n``. The variance of ``A`` adds what the position's uncertainty leaves
open, ``(∂|F̂_t|/∂s)² σ_s²`` with ``σ_s`` the frame's position interval (its
``s_ci95_range_mm``, the span's information included) as a standard deviation: every span
frame was moved to the same trajectory, so its error is common to them and their scatter
does not show it. The 95 % interval is ``A ± t₀.₉₇₅(n − 2) √var A`` (Student's
t, φ being estimated from n − 2 degrees of freedom), clipped at 0. Frame ``t``'s own force
keeps its direction (it lies in the friction cone, and so does any positive multiple) and
is scaled to ``A``; its normal and tangential parts scale with it.

A magnitude that does not follow a line over its span keeps frame ``t``'s own value and
interval: smoothing would bias it. The test: the line's residuals against frame ``t``'s
own interval (as a standard deviation, ``σ_t = (hi − lo) / 3.92``; it holds the position's
uncertainty too, so it bounds a frame's independent error from above),
``Σ (m_n − Â − B̂ x_n)² / σ_t² > χ²(n − 2)`` at :data:`LINE_TEST_LEVEL` (a contact loaded or
released within the window). So does a span of fewer than :data:`MIN_FRAMES` frames, and
a pooled interval no narrower than the frame's own (a short span at the end of a causal
window, extrapolated with few degrees of freedom: the frame alone knows more).

The frame's residual, fitted shape and ``fit`` figures stay its own fit's at the pooled
positions: what is pooled is the magnitude's estimate, not the shape.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.stats import chi2
from scipy.stats import t as student_t

from rodforce.solver.fit.support_fit import Z95
from rodforce.solver.methods.common import identifiability_notes
from rodforce.solver.problem import Force, Result

__all__ = ["LINE_TEST_LEVEL", "MIN_FRAMES", "MagnitudeTrack", "pool_magnitudes", "pooled_force"]

MIN_FRAMES = 3
"""Fewest span frames (the target's included) whose magnitudes are pooled: two frames fit
the line exactly and leave no check of it."""
LINE_TEST_LEVEL = 0.999
"""The χ² quantile above which the span's magnitudes are said not to follow a line."""


@dataclass(frozen=True)
class MagnitudeTrack:
    """One contact's magnitudes over its span.

    Attributes
    ----------
    frames : ndarray, shape (n,)
        Frame indices of the span (the target's included).
    magnitude_mN : ndarray, shape (n,)
        Each frame's magnitude estimate at the trajectory's position (mN).
    variance_mN2 : ndarray, shape (n,)
        Its variance at a fixed position (mN²), the relative weight; ``inf`` where the
        frame has no estimate.
    slope_mN_per_mm : float
        ``∂|F̂_t|/∂s`` of the target frame's force (mN/mm).
    """

    frames: np.ndarray
    magnitude_mN: np.ndarray
    variance_mN2: np.ndarray
    slope_mN_per_mm: float = 0.0

    def line_at(self, t: int, position_sd_mm: float = 0.0
                ) -> tuple[float, float, np.ndarray] | None:
        """``(A, var A, residuals (mN))`` of the weighted line fit at frame ``t`` (the
        module docstring; ``position_sd_mm`` the target position's σ_s), or None with
        fewer than :data:`MIN_FRAMES` usable frames."""
        ok = np.isfinite(self.variance_mN2) & (self.variance_mN2 > 0) \
            & np.isfinite(self.magnitude_mN)
        if int(ok.sum()) < MIN_FRAMES:
            return None
        x = self.frames[ok].astype(float) - t
        m, w = self.magnitude_mN[ok], 1.0 / self.variance_mN2[ok]
        X = np.column_stack([np.ones_like(x), x])
        P = X.T @ (w[:, None] * X)
        try:
            cov = np.linalg.inv(P)
        except np.linalg.LinAlgError:
            return None
        coef = cov @ (X.T @ (w * m))
        resid = m - X @ coef
        phi = float(np.sum(w * resid**2)) / (len(m) - 2)
        position_var = (self.slope_mN_per_mm * position_sd_mm) ** 2
        return float(coef[0]), float(cov[0, 0]) * phi + position_var, resid


def pooled_force(force: Force, track: MagnitudeTrack, t: int) -> tuple[Force, bool]:
    """Frame ``t``'s ``force`` with its magnitude pooled along ``track`` (see the module
    docstring), and whether it was pooled (False: the force unchanged)."""
    mag = force.magnitude_mN
    s_rng = force.s_ci95_range_mm
    line = track.line_at(t, 0.0 if s_rng is None else (s_rng[1] - s_rng[0]) / (2 * Z95))
    if line is None or mag <= 0 or force.ci95_range_mN is None:
        return force, False
    a, var_a, resid = line
    lo, hi = force.ci95_range_mN
    sd_own = (hi - lo) / (2 * Z95)
    dof = len(resid) - 2
    if not (math.isfinite(sd_own) and sd_own > 0) or a <= 0 \
            or float(np.sum(resid**2)) / sd_own**2 > float(chi2.ppf(LINE_TEST_LEVEL, dof)):
        return force, False
    half = float(student_t.ppf(0.975, dof)) * math.sqrt(var_a)
    if 2 * half >= hi - lo:
        return force, False
    scale = a / mag
    lo_p, hi_p = max(0.0, a - half), a + half
    return replace(force, force_mN=np.asarray(force.force_mN) * scale,
                   normal_mN=force.normal_mN * scale,
                   tangential_mN=force.tangential_mN * scale,
                   ci95_mN=max(hi_p - a, a - lo_p), ci95_range_mN=(lo_p, hi_p)), True


def pool_magnitudes(result: Result, tracks: list[MagnitudeTrack], t: int) -> list[bool]:
    """Pool each of ``result``'s forces (in its order) along its track, in place; the
    identifiability note follows the pooled intervals. Returns which were pooled."""
    own = [float(np.linalg.norm(f.force_mN)) for f in result.forces]
    notes_before = identifiability_notes(result.forces)
    done = []
    for k, tr in enumerate(tracks):
        tr = replace(tr, magnitude_mN=np.where(tr.frames == t, own[k], tr.magnitude_mN))
        result.forces[k], ok = pooled_force(result.forces[k], tr, t)
        done.append(ok)
    result.warnings = [w for w in result.warnings if w not in notes_before] \
        + identifiability_notes(result.forces)
    return done
