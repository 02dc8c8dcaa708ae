"""The fixed validation and training splits of centerline error models (issue 22, item 4).

A :class:`Split` is a seed plus the parameter ranges its error models are drawn from
(:func:`split_models`), and the seed of its frames. Both splits draw from the same ranges
with different seeds, and their frames come from different seeds too: anything tuned on
:data:`TRAINING` is scored on :data:`VALIDATION`, whose models and frames it never saw.

Ranges (one model per combination in the validation split, three in the training split):

- kernels: Gaussian convolution (σ = ℓ), Matérn (ν = 3/2 or 5/2, drawn evenly, length
  scale ℓ), four sinusoids (wavelengths uniform in [ℓ, 3ℓ]);
- correlated RMS per coordinate log-uniform in 0.03–0.3 mm, ℓ log-uniform in 2–80 mm;
- with and without 0.02 mm white noise; normal to the wire and in every coordinate;
- workstation smoothing: a GCV smoothing spline, and a least-squares B-spline with
  10–40 control points, each of a drawn correlated error plus 0.02 mm white; rendered
  images (0.25 mm/px) through a B-spline of 10–40 control points.

:data:`VALIDATION` also holds fixed reference rows: 0.1 mm white; the issue's stated case
(0.1 mm RMS Gaussian σ = 30 mm in every coordinate + 0.02 mm white); rendered images as
skeletonized and through a GCV spline. Frames are the single-frame benchmark's mix
(:mod:`rodforce.solver.evaluation.synthetic`: planar, soft-tip, 3D and three-force
families, 1–3 forces of 8–577 mN); image models use the 2D families only.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from rodforce.solver.evaluation.errors import (
    ControlPointSpline,
    ErrorModel,
    GaussianConvolved,
    GCVSpline,
    ImageCenterline,
    Matern,
    Sinusoids,
    Smoothed,
    WhiteNoise,
)
from rodforce.solver.evaluation.synthetic import Case, make_case

__all__ = ["FRAME_FAMILIES", "KERNELS", "REFERENCE_MODELS", "TRAINING", "VALIDATION",
           "Split", "SplitCase", "split_cases", "split_models", "training_cases",
           "validation_cases"]

FRAME_FAMILIES = ("planar", "soft_tip", "3d", "three_forces")
"""The single-frame benchmark's force mix."""
KERNELS = ("gaussian", "matern", "sinusoids")

REFERENCE_MODELS: tuple[ErrorModel, ...] = (
    WhiteNoise(0.1),
    GaussianConvolved(0.1, 30.0, normal_only=False, white_mm=0.02),
    ImageCenterline(None),
    ImageCenterline(GCVSpline()),
)
"""Fixed rows of the validation split: 0.1 mm white; issue 22's stated case; images
skeletonized, and smoothed by a GCV spline."""


@dataclass(frozen=True)
class Split:
    """Seeds and parameter ranges of one split of error models and frames.

    Attributes
    ----------
    name : str
    seed : int
        Seeds the models' parameters (:func:`split_models`).
    frame_seed : int
        Frame ``i`` of family ``f`` is ``make_case(default_rng(frame_seed + 1000 f + i))``.
    per_combination : int
        Models per (kernel, coordinates, white) combination and per smoothing kind.
    rms_mm, length_mm : (float, float)
        Log-uniform ranges of the correlated RMS per coordinate and of ℓ (mm).
    white_mm : tuple of float
        The white parts combined with every kernel (mm).
    n_control : (int, int)
        Range of a B-spline's control points (inclusive).
    references : tuple
        Fixed models listed first.
    """

    name: str
    seed: int
    frame_seed: int
    per_combination: int = 1
    rms_mm: tuple[float, float] = (0.03, 0.3)
    length_mm: tuple[float, float] = (2.0, 80.0)
    white_mm: tuple[float, ...] = (0.0, 0.02)
    n_control: tuple[int, int] = (10, 40)
    references: tuple[ErrorModel, ...] = ()


VALIDATION = Split("validation", seed=22_4001, frame_seed=22_400_000,
                   references=REFERENCE_MODELS)
"""The split every reported figure comes from: fixed before any tuning."""
TRAINING = Split("training", seed=22_4002, frame_seed=22_500_000, per_combination=3)
"""The split to tune on (its frames and models are disjoint from VALIDATION's)."""


def _logu(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _kernel(rng: np.random.Generator, split: Split, kernel: str, normal_only: bool,
            white_mm: float) -> GaussianConvolved | Matern | Sinusoids:
    rms = round(_logu(rng, *split.rms_mm), 3)
    length = round(_logu(rng, *split.length_mm), 1)
    if kernel == "gaussian":
        return GaussianConvolved(rms, length, normal_only, white_mm)
    if kernel == "matern":
        nu = float(rng.choice([1.5, 2.5]))
        return Matern(rms, length, nu, normal_only, white_mm)
    return Sinusoids(rms, (length, round(3 * length, 1)), 4, normal_only, white_mm)


def split_models(split: Split) -> tuple[ErrorModel, ...]:
    """The split's error models, a deterministic function of ``split`` (references first).

    Then, for each kernel × (normal, all) × white part, ``per_combination`` models with
    drawn RMS and ℓ; then per smoothing kind (GCV spline, B-spline, image + B-spline)
    ``per_combination`` models on a drawn kernel and coordinates, plus 0.02 mm white.
    """
    rng = np.random.default_rng(split.seed)
    models: list[ErrorModel] = list(split.references)
    for kernel in KERNELS:
        for normal_only in (True, False):
            for white in split.white_mm:
                for _ in range(split.per_combination):
                    models.append(_kernel(rng, split, kernel, normal_only, white))
    white = max(split.white_mm)
    for kind in ("gcv", "bspline", "image"):
        for _ in range(split.per_combination):
            k = int(rng.integers(split.n_control[0], split.n_control[1] + 1))
            if kind == "image":
                models.append(ImageCenterline(ControlPointSpline(k)))
                continue
            base = _kernel(rng, split, str(rng.choice(KERNELS)), bool(rng.integers(2)), white)
            models.append(Smoothed(base, GCVSpline() if kind == "gcv" else ControlPointSpline(k)))
    return tuple(models)


@dataclass(frozen=True)
class SplitCase:
    """One frame of one error model of a split.

    Attributes
    ----------
    row : int
        Index of the model in :func:`split_models`.
    model : ErrorModel
    family : str
    index : int
        Frame index within the family.
    frame_seed : int
        The frame is ``make_case(default_rng(frame_seed), family=family)``.
    noise_seed : tuple of int
        Seeds the error draw; keyed by the split, the model and the frame, so a draw does
        not depend on which other rows or frames are run.
    """

    row: int
    model: ErrorModel
    family: str
    index: int
    frame_seed: int
    noise_seed: tuple[int, ...]

    def frame(self) -> Case:
        """The simulated frame (the nonlinear simulator's equilibrium)."""
        return make_case(np.random.default_rng(self.frame_seed), family=self.family)

    def rng(self) -> np.random.Generator:
        """The generator of this frame's error draw."""
        return np.random.default_rng(list(self.noise_seed))


def split_cases(split: Split, frames_per_family: int,
                families: tuple[str, ...] = FRAME_FAMILIES) -> list[SplitCase]:
    """Every (model, frame) of ``split``: the same frames under every model, ordered by
    model, family, frame index; image models take only the 2D families."""
    out = []
    for row, model in enumerate(split_models(split)):
        key = zlib.crc32(repr(model).encode())
        for fam in families:
            if isinstance(model, ImageCenterline) and fam == "3d":
                continue
            fseed = split.frame_seed + 1000 * FRAME_FAMILIES.index(fam)
            for i in range(frames_per_family):
                out.append(SplitCase(row, model, fam, i, fseed + i,
                                     (split.seed, key, fseed + i)))
    return out


def validation_cases(frames_per_family: int = 8,
                     families: tuple[str, ...] = FRAME_FAMILIES) -> list[SplitCase]:
    """The validation split's cases (deterministic)."""
    return split_cases(VALIDATION, frames_per_family, families)


def training_cases(frames_per_family: int = 8,
                   families: tuple[str, ...] = FRAME_FAMILIES) -> list[SplitCase]:
    """The training split's cases (deterministic)."""
    return split_cases(TRAINING, frames_per_family, families)
