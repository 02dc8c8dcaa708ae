"""One error model for many frames: REML pooled over a recording.

A single frame often cannot tell a smooth error from small forces: the part of the error
that lies in the span of its forces' columns is absorbed by them and never reaches the
residual, and a search under white noise fits the rest with extra forces that the
likelihood prefers (:func:`rodforce.solver.model.noise_model.select_noise`). Across
frames the error is drawn afresh while the imaging chain stays the same, and each frame's
forces sit elsewhere, so what one frame's forces absorb shows in another's residual. The
pooled estimate shares the kernel, ℓ and ρ = σ_c²/σ_w² across the frames (each frame keeps
its own profiled σ_w):

    (kernel, ℓ, ρ) = argmin Σ_f −2 log L_R,f(kernel, ℓ, ρ | S_f)

(searched on the grids, then jointly in log ℓ and log ρ:
:func:`~rodforce.solver.model.noise_model.joint_minimum`), alternating with each frame's
support S_f: the subset of its white-noise search's forces chosen by the count rule *at
the pooled parameters* (the smallest K at which no further force lowers −2 log L by more
than the rule's penalty τ). Frames with given positions
(``known``) keep all their forces. Correlated error is kept when the pooled
likelihood-ratio statistic against white noise exceeds
:data:`~rodforce.solver.model.noise_model.LR_THRESHOLD`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rodforce.solver.model.noise_model import (
    ESTIMATED_KERNELS,
    LR_THRESHOLD,
    FixedEffects,
    SineBasis,
    choose_set,
    fixed_ml,
    joint_minimum,
    profile_grid,
    profiled_sigma,
    reml_at,
    subsets,
)
from rodforce.solver.problem import NoiseModel

ROUNDS = 3
"""Alternations of pooled parameters and per-frame supports."""


@dataclass
class FrameEvidence:
    """What one frame gives the pooled estimate.

    Attributes
    ----------
    R : ndarray, shape (n, d)
        Points minus the force-independent offset (mm).
    A : ndarray, shape (n*d, K*d)
        Design of the forces its white-noise fit found (node-major rows).
    N : ndarray, shape (n*d, q)
        The anchor's nuisance columns.
    s_mm : ndarray, shape (n,)
        Node arclengths (mm).
    tau : float or None
        The count rule's penalty; None when the forces are given (``known``).
    """

    R: np.ndarray
    A: np.ndarray
    N: np.ndarray
    s_mm: np.ndarray
    tau: float | None
    effects: FixedEffects = field(init=False, repr=False)
    keep: tuple[int, ...] = field(init=False)
    _reml: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        self.effects = FixedEffects(self.R, self.A, self.N, SineBasis(self.s_mm))
        self.keep = tuple(range(self.forces))
        if self.tau is not None and self.forces:
            # Start from the frame's own choice (its own error model): a start from all
            # the forces would pool the parameters of frames whose extra forces soaked
            # the error up, and stay there.
            sets = subsets(self.forces)
            self.keep = sets[choose_set(self.effects, sets, self.tau).index]

    @property
    def basis(self) -> SineBasis:
        return self.effects.basis

    @property
    def forces(self) -> int:
        return self.A.shape[1] // self.R.shape[1]

    def reml(self, kernel: str) -> np.ndarray:
        """−2 log L_R (lengths, ρ) on the current support (cached per support)."""
        key = (self.keep, kernel)
        if key not in self._reml:
            self._reml[key] = profile_grid(self.basis, kernel, self.effects.moments(self.keep))
        return self._reml[key]

    def reml_at(self, kernel: str, ell: float, rho):
        """−2 log L_R at one (kernel, ℓ) and ``rho`` (a float or an array) on the current
        support."""
        return reml_at(self.basis, kernel, self.effects.moments(self.keep), ell, rho)

    def choose_support(self, kernel: str, ell: float, rho: float) -> None:
        """The count rule at fixed (kernel, ℓ, ρ) over subsets of the frame's forces."""
        if self.tau is None or self.forces == 0:
            return
        sets = subsets(self.forces)
        ml = {c: fixed_ml(self.basis, kernel, ell, self.effects.moments(c), rho) for c in sets}
        for K in range(self.forces + 1):
            best = min((c for c in sets if len(c) == K), key=ml.__getitem__)
            gains = [ml[best] - ml[c] for c in sets
                     if len(c) == K + 1 and set(best) <= set(c)]
            if not gains or max(gains) <= self.tau:
                self.keep = best
                return


def pooled_noise(frames: list[FrameEvidence], rounds: int = ROUNDS) -> NoiseModel:
    """The error model shared by ``frames`` (module docstring); ``source`` is
    ``estimated``, ``lr_statistic`` the pooled one."""
    if not frames:
        raise ValueError("no frames to estimate an error model from")
    best = None
    for r in range(rounds):
        totals = {k: sum(f.reml(k) for f in frames) for k in ESTIMATED_KERNELS}
        fits = {k: joint_minimum(lambda ell, rhos, k=k: sum(f.reml_at(k, ell, rhos)
                                                            for f in frames), v)
                for k, v in totals.items()}
        kernel = min(fits, key=lambda k: fits[k][0])
        value, ell, rho = fits[kernel]
        best = (kernel, ell, rho, float(totals[kernel][0, 0] - value))
        previous = [f.keep for f in frames]
        if r == rounds - 1:
            break
        for f in frames:
            f.choose_support(kernel, ell, rho)
        if [f.keep for f in frames] == previous:
            break
    kernel, ell, rho, stat = best
    if stat <= LR_THRESHOLD:
        sw0 = float(np.sqrt(np.mean([
            profiled_sigma(f.basis, None, 0.0, f.R, f.effects.design(f.keep), 0.0) ** 2
            for f in frames])))
        return NoiseModel("white", sw0, lr_statistic=max(stat, 0.0))
    sw = float(np.sqrt(np.mean([
        profiled_sigma(f.basis, kernel, ell, f.R, f.effects.design(f.keep), rho) ** 2
        for f in frames])))
    return NoiseModel(kernel, sw, sw * float(np.sqrt(rho)), ell, "estimated", stat)
