"""What a calibration returns: the profile with its 95 % intervals, the fit of each frame,
warnings. :meth:`Calibration.to_dict` is the reply of ``POST /v1/calibrate``; every EI is
in N·mm², every length in mm, ``None`` (JSON ``null``) where the data cannot tell.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SHAPE_POINTS = 101
"""Points of each frame's fitted shape in the reply (for drawing)."""


def _num(v: float | None, digits: int = 10) -> float | None:
    if v is None or not np.isfinite(v):
        return None
    return float(f"{float(v):.{digits}g}")


@dataclass
class ProfileResult:
    """The stiffness profile found.

    Attributes
    ----------
    kind : {"constant", "soft_tip", "table"}
    bending_stiffness_Nmm2 : ndarray, shape (m, 2)
        Rows ``[s_mm, EI_Nmm2]``, piecewise linear in s from the tip: what a request's
        ``instrument.bending_stiffness_Nmm2`` takes (a sharp step: two rows 1e-3 mm apart).
    ci95_Nmm2 : ndarray, shape (m, 3)
        Rows ``[s_mm, lo, hi]``: the 95 % interval of EI at each row; NaN (``null``) for
        an end the data cannot bound (``hi``: the data allow a rigid segment; both: no
        load reaches it).
    tip_length_mm, tip_Nmm2, body_Nmm2 : float or None
        ``soft_tip``: the soft segment's length (where the step, or the transition,
        begins), its EI and the body's.
    tip_length_ci95_mm, tip_ci95_Nmm2, body_ci95_Nmm2 : (lo, hi) or None
    transition_mm : float or None
        ``soft_tip``: the transition length used (0: sharp).
    smoothness : float or None
        ``table``: the smoothness penalty's weight used.
    """

    kind: str
    bending_stiffness_Nmm2: np.ndarray
    ci95_Nmm2: np.ndarray
    tip_length_mm: float | None = None
    tip_Nmm2: float | None = None
    body_Nmm2: float | None = None
    tip_length_ci95_mm: tuple[float, float] | None = None
    tip_ci95_Nmm2: tuple[float | None, float | None] | None = None
    body_ci95_Nmm2: tuple[float | None, float | None] | None = None
    transition_mm: float | None = None
    smoothness: float | None = None

    def to_dict(self) -> dict:
        out: dict = {
            "kind": self.kind,
            "bending_stiffness_Nmm2": [[_num(s), _num(e)] for s, e in self.bending_stiffness_Nmm2],
            "ci95_Nmm2": [[_num(s), _num(lo), _num(hi)] for s, lo, hi in self.ci95_Nmm2],
        }
        if self.kind == "soft_tip":
            out.update(
                tip_length_mm=_num(self.tip_length_mm), tip_Nmm2=_num(self.tip_Nmm2),
                body_Nmm2=_num(self.body_Nmm2),
                tip_length_ci95_mm=_pair(self.tip_length_ci95_mm),
                tip_ci95_Nmm2=_pair(self.tip_ci95_Nmm2),
                body_ci95_Nmm2=_pair(self.body_ci95_Nmm2),
                transition_mm=_num(self.transition_mm))
        if self.kind == "table":
            out["smoothness"] = _num(self.smoothness)
        return out

    def stiffness_at(self, s_mm: np.ndarray) -> np.ndarray:
        """EI (N·mm²) at ``s_mm``, piecewise linear in the table (as the model reads it)."""
        t = self.bending_stiffness_Nmm2
        return np.interp(s_mm, t[:, 0], t[:, 1])


def _pair(p) -> list | None:
    return None if p is None else [_num(p[0]), _num(p[1])]


@dataclass
class FrameFit:
    """How the calibrated model fits one frame.

    ``fitted_points_mm`` (n, d) is the model's shape and ``s_nodes_mm`` (n,) its nodes'
    arclength; ``load_positions_mm`` (K, d) where each load acts on it; residuals in mm,
    ``noise_sigma_mm`` the residual per coordinate (the frame's weight is its inverse),
    ``point_noise_mm`` the model-free noise seen in the points.
    """

    index: int
    id: str | int | None
    point_order: str
    point_order_source: str
    rms_residual_mm: float
    max_residual_mm: float
    noise_sigma_mm: float
    point_noise_mm: float
    fitted_points_mm: np.ndarray
    s_nodes_mm: np.ndarray
    loads_s_mm: np.ndarray
    load_positions_mm: np.ndarray

    def to_dict(self) -> dict:
        n = len(self.s_nodes_mm)
        idx = np.unique(np.linspace(0, n - 1, min(n, SHAPE_POINTS)).round().astype(int))
        return {
            "index": self.index, "id": self.id, "point_order": self.point_order,
            "point_order_source": self.point_order_source,
            "rms_residual_mm": _num(self.rms_residual_mm),
            "max_residual_mm": _num(self.max_residual_mm),
            "noise_sigma_mm": _num(self.noise_sigma_mm),
            "point_noise_mm": _num(self.point_noise_mm),
            "loads": [{"s_mm": _num(s), "position_mm": [_num(v) for v in p]}
                      for s, p in zip(self.loads_s_mm, self.load_positions_mm, strict=True)],
            "shape_mm": [[_num(v) for v in p] for p in self.fitted_points_mm[idx]],
            "shape_s_mm": [_num(v) for v in self.s_nodes_mm[idx]],
        }


@dataclass
class CalibrationFit:
    """The fit over all frames.

    ``variance_factor``: the weighted residual's variance per degree of freedom (Birge
    ratio); ``correlation_factor``: the largest Newey–West widening of a parameter's
    variance (1: residuals look white).
    """

    frames: list[FrameFit]
    rms_residual_mm: float
    noise_sigma_mm: float
    variance_factor: float
    correlation_factor: float
    iterations: int
    converged: bool

    def to_dict(self) -> dict:
        return {"frames": [f.to_dict() for f in self.frames],
                "rms_residual_mm": _num(self.rms_residual_mm),
                "noise_sigma_mm": _num(self.noise_sigma_mm),
                "variance_factor": _num(self.variance_factor),
                "correlation_factor": _num(self.correlation_factor),
                "iterations": int(self.iterations), "converged": bool(self.converged)}


@dataclass
class Calibration:
    """A calibration's result: ``profile``, ``fit``, ``warnings`` (the reply's fields)."""

    profile: ProfileResult
    fit: CalibrationFit
    warnings: list[str] = field(default_factory=list)
    time_ms: float = 0.0

    def to_dict(self) -> dict:
        """The reply of ``POST /v1/calibrate`` (JSON-able)."""
        return {"profile": self.profile.to_dict(), "fit": self.fit.to_dict(),
                "warnings": list(self.warnings), "time_ms": round(float(self.time_ms), 3)}
