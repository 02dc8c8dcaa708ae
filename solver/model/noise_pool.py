"""One error model for many frames: REML pooled over a recording.

A single frame often cannot tell a smooth error from small forces: the part of the error
that lies in the span of its forces' columns is absorbed by them and never reaches the
residual, and a search under white noise fits the rest with extra forces that the
likelihood prefers (:func:`rodforce.solver.model.noise_model.select_noise`). Across
frames the error is drawn afresh while the imaging chain stays the same, and each frame's
forces sit elsewhere, so what one frame's forces absorb shows in another's residual. The
pooled estimate shares the kernel, ℓ and ρ = σ_c²/σ_w² across the frames (each frame keeps
its own profiled σ_w):

    (kernel, ℓ, ρ) = argmin Σ_f −2 log L_R,f(kernel, ℓ, ρ | S_f),

alternating with each frame's support S_f: the subset of its white-noise search's forces
chosen by the count rule *at the pooled parameters* (the smallest K at which no further
force lowers −2 log L by more than the rule's penalty τ). Frames with given positions
(``known``) keep all their forces. Correlated error is kept when the pooled
likelihood-ratio statistic against white noise exceeds
:data:`~rodforce.solver.model.noise_model.LR_THRESHOLD`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from rodforce.solver.model.noise_model import (
    ESTIMATED_KERNELS,
    LENGTH_GRID_MM,
    LR_THRESHOLD,
    RHO_GRID,
    Moments,
    SineBasis,
    fixed_ml,
    parabola_log,
    profiled_sigma,
    profiles,
    select_noise,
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
    basis: SineBasis = field(init=False)
    keep: tuple[int, ...] = field(init=False)
    _cache: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        self.basis = SineBasis(self.s_mm)
        self.keep = tuple(range(self.forces))
        if self.tau is not None and self.forces:
            # Start from the frame's own choice (its own error model): a start from all
            # the forces would pool the parameters of frames whose extra forces soaked
            # the error up, and stay there.
            subsets = self.subsets()
            choice, _ = select_noise(self.R, subsets, self.A, self.N, self.s_mm, self.tau,
                                     self.basis)
            self.keep = subsets[choice.index]

    def subsets(self) -> list[tuple[int, ...]]:
        return [c for k in range(self.forces + 1)
                for c in itertools.combinations(range(self.forces), k)]

    @property
    def forces(self) -> int:
        return self.A.shape[1] // self.R.shape[1]

    def moments(self, keep: tuple[int, ...]) -> Moments:
        if keep not in self._cache:
            n, d = self.R.shape
            X = np.concatenate([self.A[:, [k * d + c for k in keep for c in range(d)]],
                                self.N], 1)
            Xn = X / np.maximum(np.linalg.norm(X, axis=0), 1e-300)[None, :]
            self._cache[keep] = (Moments.of(self.basis, self.R, Xn.reshape(n, d, -1)), X)
        return self._cache[keep][0]

    def design(self, keep: tuple[int, ...]) -> np.ndarray:
        self.moments(keep)
        return self._cache[keep][1]

    def reml(self, kernel: str) -> np.ndarray:
        """−2 log L_R (lengths, ρ) on the current support."""
        mo = self.moments(self.keep)
        return np.array([profiles(self.basis, kernel, ell, mo, RHO_GRID)[0]
                         for ell in LENGTH_GRID_MM])

    def choose_support(self, kernel: str, ell: float, rho: float) -> None:
        """The count rule at fixed (kernel, ℓ, ρ) over subsets of the frame's forces."""
        if self.tau is None or self.forces == 0:
            return
        subsets = self.subsets()
        ml = {c: fixed_ml(self.basis, kernel, ell, self.moments(c), rho) for c in subsets}
        for K in range(self.forces + 1):
            best = min((c for c in subsets if len(c) == K), key=ml.__getitem__)
            gains = [ml[best] - ml[c] for c in subsets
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
        fits = {}
        for kernel in ESTIMATED_KERNELS:
            total = sum(f.reml(kernel) for f in frames)
            i, j = np.unravel_index(np.argmin(total[:, 1:]), total[:, 1:].shape)
            fits[kernel] = (float(total[i, j + 1]), int(i), int(j) + 1, total)
        kernel = min(fits, key=lambda k: fits[k][0])
        value, i, j, total = fits[kernel]
        ell = parabola_log(LENGTH_GRID_MM, total[:, j], i)
        rho = parabola_log(RHO_GRID[1:], total[i, 1:], j - 1)
        stat = float(total[0, 0] - value)
        previous = [f.keep for f in frames]
        best = (kernel, ell, rho, stat)
        if r == rounds - 1:
            break
        for f in frames:
            f.choose_support(kernel, ell, rho)
        if [f.keep for f in frames] == previous:
            break
    kernel, ell, rho, stat = best
    sw = float(np.sqrt(np.mean([
        profiled_sigma(f.basis, kernel, ell, f.R, f.design(f.keep), rho) ** 2
        for f in frames])))
    if stat <= LR_THRESHOLD:
        sw0 = float(np.sqrt(np.mean([
            profiled_sigma(f.basis, None, 0.0, f.R, f.design(f.keep), 0.0) ** 2
            for f in frames])))
        return NoiseModel("white", sw0, lr_statistic=max(stat, 0.0))
    return NoiseModel(kernel, sw, sw * float(np.sqrt(rho)), ell, "estimated", stat)
