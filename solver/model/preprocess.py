"""Centerline preprocessing: units, point order, de-duplication, smoothing, arclength.

The measured points stay the data of the fit (their noise is independent, which is
what makes the least-squares covariance honest); the smoothed curve only supplies
the arclength of each point and the shape on which the model is first linearized.
Arclength is computed on the smoothed curve because raw noisy points stretch it by
several percent (0.1 mm noise at 0.38 mm spacing), and every force estimate with it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.ndimage import convolve1d
from scipy.signal import savgol_coeffs

from rodforce.errors import InputError
from rodforce.solver import jit
from rodforce.solver.model import rod_jit
from rodforce.solver.problem import Smoothing


@dataclass
class Centerline:
    """A preprocessed centerline, tip to base.

    Attributes
    ----------
    raw_mm : ndarray, shape (n, d)
        Measured points (mm), duplicates removed, tip first.
    smooth_mm : ndarray, shape (n, d)
        Smoothed points (mm), one per measured point.
    s_mm : ndarray, shape (n,)
        Arclength of each point from the tip, on the smoothed curve (mm).
    tangents : ndarray, shape (n, d)
        Unit tangents of the smoothed curve, pointing tip -> base.
    noise_sigma_mm : float
        Model-free noise per coordinate of ``raw_mm`` (:func:`noise_sigma_mm`), computed
        once here for the smoothing window, the count rule and the fit-quality check.
    """

    raw_mm: np.ndarray
    smooth_mm: np.ndarray
    s_mm: np.ndarray
    tangents: np.ndarray
    noise_sigma_mm: float

    @property
    def length_mm(self) -> float:
        return float(self.s_mm[-1])

    @property
    def dim(self) -> int:
        return int(self.raw_mm.shape[1])


def to_tip_to_base_mm(
    points: np.ndarray,
    order: str = "tip_to_base",
    units: str = "mm",
    pixel_spacing_mm: float | None = None,
) -> np.ndarray:
    """Convert input points to mm, ordered from the tip.

    Parameters
    ----------
    points : array_like, shape (n, d)
    order : {"tip_to_base", "base_to_tip"}
    units : {"mm", "px"}
    pixel_spacing_mm : float, optional
        Size of one pixel (mm); required when ``units == "px"``.
    """
    p = np.asarray(points, dtype=float)
    if units == "px":
        if pixel_spacing_mm is None or not pixel_spacing_mm > 0:
            raise InputError("pixel_spacing_mm", "must be > 0 when units is 'px'")
        p = p * float(pixel_spacing_mm)
    elif units != "mm":
        raise InputError("units", f"unknown unit {units!r}")
    if order == "base_to_tip":
        p = p[::-1]
    elif order != "tip_to_base":
        raise InputError("order", f"unknown order {order!r}")
    return np.ascontiguousarray(p)


def arclength(points: np.ndarray) -> np.ndarray:
    """Cumulative chord length, shape (n,), starting at 0 (mm)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def unit_tangents(points: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Unit tangents (n, d) by second-order finite differences in s."""
    if jit.CACHED and len(points) >= 3:  # the same numbers, compiled (rod_jit)
        return rod_jit.unit_tangents(np.ascontiguousarray(points, dtype=float),
                                     np.ascontiguousarray(s, dtype=float))
    t = np.gradient(points, s, axis=0, edge_order=2)
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def drop_duplicates(points: np.ndarray, tol_mm: float = 1e-9) -> np.ndarray:
    """Remove consecutive points closer than ``tol_mm`` (mm)."""
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) > tol_mm
    return points[keep]


# Rows of a 4th difference have squared weights 1 + 16 + 36 + 16 + 1.
_D4_VAR = 70.0
_MAD_TO_SIGMA = 1.0 / 0.6744897501960817


def noise_sigma_mm(points_mm: np.ndarray) -> float:
    """Noise per coordinate (mm) of a measured centerline, without any model.

    The 4th finite difference of a smooth curve sampled at ~0.4 mm is negligible
    (h⁴ p'''' ≪ 0.01 mm), while independent noise of σ per coordinate gives it the
    variance 70 σ². A median absolute deviation makes the estimate robust to the few
    samples near a contact, where p''' jumps. Correlated (smooth) errors are invisible
    to it by construction.

    Parameters
    ----------
    points_mm : ndarray, shape (n, d)
    """
    p = np.asarray(points_mm, dtype=float)
    if len(p) < 12:
        return 0.0
    d4 = np.diff(p, n=4, axis=0).ravel()
    return float(np.median(np.abs(d4)) * _MAD_TO_SIGMA / np.sqrt(_D4_VAR))


# Window at 0.1 mm noise, and its range. The arclength stretch from the smoothed
# curve's residual wiggle grows like σ² / W³ for a window of W samples, so holding it
# fixed means W ∝ σ^(2/3). The 8 mm reference and the exponent were chosen from a
# window sweep on simulated frames at 0.1 and 0.25 mm noise (benchmarks/smoothing.py).
WINDOW_AT_0P1_MM = 8.0
WINDOW_RANGE_MM = (4.0, 30.0)


def auto_window_mm(points: np.ndarray, sigma_mm: float | None = None) -> float:
    """Savitzky–Golay window (mm) for the noise of ``points`` (n, d); ``sigma_mm`` is
    that noise when already known (else it is estimated here)."""
    sigma = noise_sigma_mm(points) if sigma_mm is None else sigma_mm
    w = WINDOW_AT_0P1_MM * (max(sigma, 1e-6) / 0.1) ** (2.0 / 3.0)
    return float(np.clip(w, *WINDOW_RANGE_MM))


def smooth(
    points: np.ndarray, smoothing: Smoothing, sigma_mm: float | None = None
) -> np.ndarray:
    """Savitzky–Golay smoothing of each coordinate with a window given in mm.

    The window in samples is the window in mm over the median point spacing,
    made odd and kept above ``polyorder + 2``; the ends use polynomial fits
    (``mode="interp"``) so the tip is not pulled toward a mirror image.
    """
    window_mm = smoothing.window_mm
    if window_mm is None:
        window_mm = auto_window_mm(points, sigma_mm)
    if smoothing.method == "none" or window_mm <= 0:
        return points.copy()
    spacing = float(np.median(np.linalg.norm(np.diff(points, axis=0), axis=1)))
    win = int(round(window_mm / max(spacing, 1e-12)))
    win = max(win, smoothing.polyorder + 2)
    win += 1 - win % 2
    if win > len(points):
        win = len(points) - (1 - len(points) % 2)
    if win <= smoothing.polyorder:
        return points.copy()
    return savgol_interp(points, win, smoothing.polyorder)


@lru_cache(maxsize=64)
def _savgol_operators(win: int, polyorder: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Convolution coefficients (win,) and the end operators (win // 2, win) of
    ``savgol_filter(..., mode="interp")``: the first and last ``win // 2`` outputs are
    a degree-``polyorder`` fit to the ``win`` samples at that end, evaluated there."""
    half = win // 2
    V = np.vander(np.arange(win, dtype=float), polyorder + 1)
    fit = V @ np.linalg.pinv(V)  # (win, win): least-squares polynomial projector
    return savgol_coeffs(win, polyorder), fit[:half].copy(), fit[win - half:].copy()


def savgol_interp(x: np.ndarray, win: int, polyorder: int) -> np.ndarray:
    """``scipy.signal.savgol_filter(x, win, polyorder, axis=0, mode="interp")`` (x (n, d),
    n ≥ win) with the coefficients and end fits cached per (win, polyorder): the same
    numbers to rounding, without refitting the end polynomials every frame (0.8 of the
    0.9 ms the filter took per 532-node frame)."""
    coeffs, first, last = _savgol_operators(win, polyorder)
    out = convolve1d(x, coeffs, axis=0, mode="constant")
    half = win // 2
    if half:
        out[:half] = first @ x[:win]
        out[-half:] = last @ x[-win:]
    return out


def prepare(points_mm: np.ndarray, smoothing: Smoothing) -> Centerline:
    """Preprocess a tip-to-base centerline in mm (see module docstring)."""
    raw = drop_duplicates(np.asarray(points_mm, dtype=float))
    if len(raw) < 8:
        raise InputError("centerline.points", "need at least 8 distinct points")
    sigma = noise_sigma_mm(raw)
    sm = smooth(raw, smoothing, sigma)
    s = arclength(sm)
    if np.any(np.diff(s) <= 0):
        # Smoothing folded two samples onto each other: fall back to the raw chord.
        sm = raw.copy()
        s = arclength(sm)
    return Centerline(
        raw_mm=raw, smooth_mm=sm, s_mm=s, tangents=unit_tangents(sm, s), noise_sigma_mm=sigma
    )
