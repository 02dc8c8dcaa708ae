"""Centerline error models for evaluation: correlated error along the wire, white noise,
the smoothing imaging workstations apply, and the fixed validation and training splits.

Every model is a frozen dataclass with ``draw(points_mm, s_mm, rng)`` returning a noisy
copy of a true centerline (``points_mm`` (n, d) mm, tip → base, about evenly spaced along
the arclength ``s_mm`` (n,) mm). Common definitions:

- **RMS per coordinate** ``rms_mm``: the correlated part ``E`` (n, d) of one frame is
  rescaled so that ``sqrt(sum(E**2) / (n d)) == rms_mm`` exactly, whether it lies in every
  coordinate or normal to the wire only (so a normal-only error of the same RMS moves the
  wire across itself by ``rms_mm · sqrt(d / (d − 1))`` RMS).
- **normal only** (``normal_only=True``): the tangent component ``(E_i · t_i) t_i`` of each
  point's draw is removed *before* the rescaling; ``t_i`` is the unit tangent of the true
  centerline (``numpy.gradient`` along ``s_mm``). Otherwise every coordinate errs.
- **white part** ``white_mm``: independent N(0, white_mm²) in every coordinate of every
  point, added after the rescaling (so the total RMS is ``sqrt(rms² + white²)``).

Kernels of the correlated part (independent per coordinate before projection):

- :class:`GaussianConvolved` — issue 22's definition: independent N(0, 1) at the points,
  convolved along s with a Gaussian kernel ``exp(−Δs² / (2 ℓ²))`` of standard deviation
  ``ℓ = length_mm`` summed over the points (truncated at ``|Δs| ≤ 3ℓ`` and at the wire's
  ends, no renormalization there). Away from the ends its autocorrelation is
  ``exp(−r² / (4 ℓ²))`` (Gaussian of length ``√2 ℓ``).
- :class:`Matern` — a stationary Gaussian process along s with the Matérn ν = 3/2 or 5/2
  correlation of length scale ``ℓ``, drawn through a Cholesky factor of the kernel matrix
  on the frame's s.
- :class:`Sinusoids` — ``n_modes`` sinusoids per coordinate, amplitudes N(0, 1), phases
  uniform in [0, 2π), wavelengths uniform in ``wavelength_mm``.

Workstation smoothing (:class:`Smoothed` wraps any model): :class:`GCVSpline` (a cubic
smoothing spline per coordinate against the noisy curve's own chord arclength,
``scipy.interpolate.make_smoothing_spline``, λ by generalized cross-validation) and
:class:`ControlPointSpline` (a least-squares cubic B-spline with ``n_control`` control
points, uniform clamped knots in the chord arclength, as a hand-placed 3D Slicer curve);
both are evaluated back at the input points' parameters. :class:`ImageCenterline`
renders and skeletonizes (:mod:`rodforce.solver.evaluation.imaging`, 0.25 mm/px), then
optionally smooths. The splits (:data:`VALIDATION`, :data:`TRAINING`) and their cases are
in :mod:`rodforce.solver.evaluation.error_split`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Protocol

import numpy as np
from scipy.interpolate import make_lsq_spline, make_smoothing_spline

__all__ = ["ControlPointSpline", "ErrorModel", "GCVSpline", "GaussianConvolved",
           "ImageCenterline", "Matern", "Smoothed", "Sinusoids", "WhiteNoise", "columns",
           "realize", "tangents"]

TRUNCATE_SIGMAS = 3.0
"""The Gaussian kernel is cut at ±``TRUNCATE_SIGMAS`` · ℓ."""


class ErrorModel(Protocol):
    """Anything with ``draw(points_mm (n, d), s_mm (n,), rng) -> (m, d)`` noisy points."""

    def draw(self, points_mm: np.ndarray, s_mm: np.ndarray,
             rng: np.random.Generator) -> np.ndarray: ...


def tangents(points_mm: np.ndarray, s_mm: np.ndarray) -> np.ndarray:
    """Unit tangents (n, d) of a centerline ``points_mm`` (n, d) mm along ``s_mm`` (n,) mm."""
    t = np.gradient(np.asarray(points_mm, float), np.asarray(s_mm, float), axis=0)
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def _finish(corr: np.ndarray, points_mm: np.ndarray, s_mm: np.ndarray,
            rng: np.random.Generator, rms_mm: float, normal_only: bool,
            white_mm: float) -> np.ndarray:
    """Project (normal only), rescale ``corr`` (n, d) to ``rms_mm`` per coordinate, add
    the white part; returns the noisy points (n, d) mm."""
    if normal_only:
        t = tangents(points_mm, s_mm)
        corr = corr - np.sum(corr * t, axis=1, keepdims=True) * t
    norm = float(np.sqrt(np.mean(corr**2)))
    corr = corr * (rms_mm / norm if norm > 0 else 0.0)
    out = np.asarray(points_mm, float) + corr
    if white_mm > 0:
        out = out + rng.normal(0.0, white_mm, out.shape)
    return out


def _coords(normal_only: bool) -> str:
    return "normal" if normal_only else "all"


@dataclass(frozen=True)
class WhiteNoise:
    """Independent N(0, ``white_mm``²) in every coordinate of every point (mm)."""

    white_mm: float

    def draw(self, points_mm: np.ndarray, s_mm: np.ndarray,
             rng: np.random.Generator) -> np.ndarray:
        """Noisy points (n, d) mm."""
        return np.asarray(points_mm, float) + rng.normal(0.0, self.white_mm,
                                                         np.shape(points_mm))

    def autocorrelation(self, lag_mm: np.ndarray) -> np.ndarray:
        """1 at lag 0, else 0."""
        return (np.asarray(lag_mm, float) == 0).astype(float)

    def columns(self) -> dict[str, str]:
        return {"rms": "–", "kernel": "white", "length": "–", "coords": "all",
                "white": f"{self.white_mm:g}", "smoothing": "–"}


@dataclass(frozen=True)
class GaussianConvolved:
    """White N(0, 1) per point and coordinate convolved along s with a Gaussian kernel.

    Attributes
    ----------
    rms_mm : float
        RMS per coordinate of the correlated part (mm), exact in every frame.
    length_mm : float
        The kernel's standard deviation ℓ (mm); truncated at ±3ℓ and at the ends.
        The error's own autocorrelation is Gaussian with length √2 ℓ.
    normal_only : bool
        Remove the tangent component before rescaling.
    white_mm : float
        White part (mm per coordinate) added on top.
    """

    rms_mm: float
    length_mm: float
    normal_only: bool = False
    white_mm: float = 0.0

    def draw(self, points_mm: np.ndarray, s_mm: np.ndarray,
             rng: np.random.Generator) -> np.ndarray:
        """Noisy points (n, d) mm."""
        s = np.asarray(s_mm, float)
        ds = s[:, None] - s[None, :]
        w = np.exp(-0.5 * (ds / self.length_mm) ** 2)
        w[np.abs(ds) > TRUNCATE_SIGMAS * self.length_mm] = 0.0
        corr = w @ rng.standard_normal(np.shape(points_mm))
        return _finish(corr, points_mm, s, rng, self.rms_mm, self.normal_only, self.white_mm)

    def autocorrelation(self, lag_mm: np.ndarray) -> np.ndarray:
        """Stationary autocorrelation ``exp(−r² / (4 ℓ²))`` (untruncated kernel)."""
        return np.exp(-(np.asarray(lag_mm, float) / self.length_mm) ** 2 / 4.0)

    def columns(self) -> dict[str, str]:
        return {"rms": f"{self.rms_mm:g}", "kernel": "Gaussian conv.",
                "length": f"σ {self.length_mm:g}", "coords": _coords(self.normal_only),
                "white": f"{self.white_mm:g}", "smoothing": "–"}


def matern_correlation(r: np.ndarray, nu: float) -> np.ndarray:
    """Matérn correlation at ``r`` = lag / ℓ (dimensionless), ν = 1.5 or 2.5."""
    r = np.abs(np.asarray(r, float))
    if nu == 1.5:
        a = np.sqrt(3.0) * r
        return (1.0 + a) * np.exp(-a)
    if nu == 2.5:
        a = np.sqrt(5.0) * r
        return (1.0 + a + a**2 / 3.0) * np.exp(-a)
    raise ValueError(f"nu must be 1.5 or 2.5, got {nu}")


@lru_cache(maxsize=16)
def _matern_factor(s_bytes: bytes, length_mm: float, nu: float) -> np.ndarray:
    """Lower Cholesky factor (n, n) of the Matérn matrix on s (cached per frame grid)."""
    s = np.frombuffer(s_bytes)
    k = matern_correlation((s[:, None] - s[None, :]) / length_mm, nu)
    for jitter in (1e-10, 1e-8, 1e-6, 1e-4):
        try:
            return np.linalg.cholesky(k + jitter * np.eye(len(s)))
        except np.linalg.LinAlgError:
            continue
    raise np.linalg.LinAlgError("Matérn matrix not positive definite even with jitter")


@dataclass(frozen=True)
class Matern:
    """A Gaussian process along s with Matérn correlation (ν = 3/2 or 5/2).

    ``k(r) = (1 + a) e^{−a}``, ``a = √3 r / ℓ`` (ν = 3/2), or
    ``(1 + a + a²/3) e^{−a}``, ``a = √5 r / ℓ`` (ν = 5/2); drawn as ``L z`` with
    ``L L^T = K + jitter I`` on the frame's s, independently per coordinate.

    Attributes
    ----------
    rms_mm : float
        RMS per coordinate (mm), exact in every frame.
    length_mm : float
        Length scale ℓ (mm).
    nu : float
        1.5 or 2.5.
    normal_only : bool
    white_mm : float
    """

    rms_mm: float
    length_mm: float
    nu: float = 1.5
    normal_only: bool = False
    white_mm: float = 0.0

    def draw(self, points_mm: np.ndarray, s_mm: np.ndarray,
             rng: np.random.Generator) -> np.ndarray:
        """Noisy points (n, d) mm."""
        s = np.ascontiguousarray(s_mm, dtype=float)
        chol = _matern_factor(s.tobytes(), float(self.length_mm), float(self.nu))
        corr = chol @ rng.standard_normal(np.shape(points_mm))
        return _finish(corr, points_mm, s, rng, self.rms_mm, self.normal_only, self.white_mm)

    def autocorrelation(self, lag_mm: np.ndarray) -> np.ndarray:
        """The Matérn correlation at ``lag_mm``."""
        return matern_correlation(np.asarray(lag_mm, float) / self.length_mm, self.nu)

    def columns(self) -> dict[str, str]:
        return {"rms": f"{self.rms_mm:g}", "kernel": f"Matérn {int(2 * self.nu)}/2",
                "length": f"ℓ {self.length_mm:g}", "coords": _coords(self.normal_only),
                "white": f"{self.white_mm:g}", "smoothing": "–"}


@dataclass(frozen=True)
class Sinusoids:
    """A mixture of sinusoids along s per coordinate.

    Each coordinate gets ``n_modes`` terms ``a sin(2π s / λ + φ)`` with ``a ~ N(0, 1)``,
    ``φ ~ U[0, 2π)``, ``λ ~ U(wavelength_mm)``; then projection and rescaling as for
    every model.

    Attributes
    ----------
    rms_mm : float
    wavelength_mm : (float, float)
        Range of the wavelengths (mm).
    n_modes : int
    normal_only : bool
    white_mm : float
    """

    rms_mm: float
    wavelength_mm: tuple[float, float]
    n_modes: int = 4
    normal_only: bool = False
    white_mm: float = 0.0

    def draw(self, points_mm: np.ndarray, s_mm: np.ndarray,
             rng: np.random.Generator) -> np.ndarray:
        """Noisy points (n, d) mm."""
        s = np.asarray(s_mm, float)
        n, d = np.shape(points_mm)
        lam = rng.uniform(*self.wavelength_mm, (self.n_modes, d))
        phase = rng.uniform(0.0, 2 * np.pi, (self.n_modes, d))
        amp = rng.standard_normal((self.n_modes, d))
        corr = np.einsum("md,nmd->nd", amp,
                         np.sin(2 * np.pi * s[:, None, None] / lam[None] + phase[None]))
        return _finish(corr, points_mm, s, rng, self.rms_mm, self.normal_only, self.white_mm)

    def autocorrelation(self, lag_mm: np.ndarray) -> np.ndarray:
        """``E[cos(2π r / λ)]`` over the wavelength range (the stationary correlation)."""
        lo, hi = self.wavelength_mm
        lam = np.linspace(lo, hi, 401)
        r = np.asarray(lag_mm, float)
        return np.mean(np.cos(2 * np.pi * r[..., None] / lam), axis=-1)

    def columns(self) -> dict[str, str]:
        lo, hi = self.wavelength_mm
        return {"rms": f"{self.rms_mm:g}", "kernel": f"{self.n_modes} sinusoids",
                "length": f"λ {lo:g}–{hi:g}", "coords": _coords(self.normal_only),
                "white": f"{self.white_mm:g}", "smoothing": "–"}


def chord_arclength(points_mm: np.ndarray) -> np.ndarray:
    """Cumulative chord length (n,) mm of a polyline (n, d), strictly increasing."""
    step = np.linalg.norm(np.diff(np.asarray(points_mm, float), axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(np.maximum(step, 1e-9))])


@dataclass(frozen=True)
class GCVSpline:
    """A cubic smoothing spline per coordinate against the curve's chord arclength.

    ``scipy.interpolate.make_smoothing_spline``: ``lam=None`` picks the penalty by
    generalized cross-validation per coordinate, as workstation software does.
    """

    lam: float | None = None

    def smooth(self, points_mm: np.ndarray) -> np.ndarray:
        """The smoothed curve (n, d) mm, evaluated at the input points' arclengths."""
        x = chord_arclength(points_mm)
        return np.stack([make_smoothing_spline(x, y, lam=self.lam)(x)
                         for y in np.asarray(points_mm, float).T], axis=1)

    def label(self) -> str:
        return "GCV spline" if self.lam is None else f"spline λ {self.lam:g}"


@dataclass(frozen=True)
class ControlPointSpline:
    """A least-squares cubic B-spline with ``n_control`` control points (a Slicer curve).

    Clamped knots uniform in the chord arclength (``n_control − 2`` distinct knots),
    fitted to every coordinate at once by ``scipy.interpolate.make_lsq_spline``.
    """

    n_control: int

    def smooth(self, points_mm: np.ndarray) -> np.ndarray:
        """The fitted curve (n, d) mm, evaluated at the input points' arclengths."""
        if self.n_control < 4:
            raise ValueError(f"a cubic B-spline needs >= 4 control points, got {self.n_control}")
        x = chord_arclength(points_mm)
        inner = np.linspace(x[0], x[-1], self.n_control - 2)
        knots = np.concatenate([[x[0]] * 3, inner, [x[-1]] * 3])
        return make_lsq_spline(x, np.asarray(points_mm, float), knots, k=3)(x)

    def label(self) -> str:
        return f"B-spline {self.n_control} control pts"


Smoother = GCVSpline | ControlPointSpline


@dataclass(frozen=True)
class Smoothed:
    """``error`` drawn, then smoothed by ``smoother`` as a workstation would."""

    error: WhiteNoise | GaussianConvolved | Matern | Sinusoids
    smoother: Smoother

    def draw(self, points_mm: np.ndarray, s_mm: np.ndarray,
             rng: np.random.Generator) -> np.ndarray:
        """Smoothed noisy points (n, d) mm."""
        return self.smoother.smooth(self.error.draw(points_mm, s_mm, rng))

    def columns(self) -> dict[str, str]:
        return {**self.error.columns(), "smoothing": self.smoother.label()}


@dataclass(frozen=True)
class ImageCenterline:
    """Render at ``pixel_mm`` per pixel, skeletonize, then ``smoother`` (None: raw pixels).

    2D only (:func:`rodforce.solver.evaluation.imaging.segmented_points`: attenuation
    through a 0.89 mm wire, 1 px blur, Poisson noise, mid-range threshold, skeleton). The
    result has its own point count ``m`` and starts ``tip_shortfall_mm`` past the true tip
    (:meth:`segment`); needs scikit-image.
    """

    smoother: Smoother | None = None
    pixel_mm: float = 0.25

    def segment(self, points_mm: np.ndarray, rng: np.random.Generator
                ) -> tuple[np.ndarray, float] | None:
        """``(points (m, 2) mm tip → base, tip_shortfall_mm)``, or None (no curve found)."""
        from rodforce.solver.evaluation.imaging import centerline, orient_tip_first, render

        pts = centerline(*render(points_mm, rng, self.pixel_mm), self.pixel_mm)
        if pts is None or len(pts) < 50:
            return None
        pts, short = orient_tip_first(pts, np.asarray(points_mm, float)[0])
        return (pts if self.smoother is None else self.smoother.smooth(pts)), short

    def draw(self, points_mm: np.ndarray, s_mm: np.ndarray,
             rng: np.random.Generator) -> np.ndarray:
        """Segmented points (m, 2) mm; raises ``RuntimeError`` when nothing is found."""
        seg = self.segment(points_mm, rng)
        if seg is None:
            raise RuntimeError("segmentation found no open curve")
        return seg[0]

    def columns(self) -> dict[str, str]:
        return {"rms": "–", "kernel": f"image {self.pixel_mm:g} mm/px", "length": "–",
                "coords": "2D", "white": "–",
                "smoothing": "skeleton" if self.smoother is None else self.smoother.label()}


def columns(model: ErrorModel) -> dict[str, str]:
    """The table columns stating a model: rms, kernel, length, coords, white, smoothing."""
    return model.columns()  # type: ignore[attr-defined]


def realize(model: ErrorModel, points_mm: np.ndarray, s_mm: np.ndarray,
            rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
    """A frame's noisy centerline and the arclength (mm) it starts past the true tip.

    Returns ``(points (m, d) mm, tip_shortfall_mm)`` — 0 except for image models — or
    None when an image model found no curve.
    """
    if isinstance(model, ImageCenterline):
        return model.segment(points_mm, rng)
    return model.draw(points_mm, s_mm, rng), 0.0
