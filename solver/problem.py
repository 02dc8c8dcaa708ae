"""Plain inputs and outputs of the solver (no HTTP, no pydantic).

The application layer (``app``) validates requests and builds a :class:`Problem`;
the solver returns a :class:`Result` that ``app`` renders. Every array is in mm,
mN or N·mm²; arclength ``s`` is measured from the distal tip.
"""

from __future__ import annotations

import json
import math
import typing
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from rodforce.errors import InputError

Method = Literal["auto", "known", "paper", "convex", "global"]
METHOD_NAMES: tuple[str, ...] = typing.get_args(Method)
"""The request's method names, in the order the docs list them (the one list)."""
Sliding = Literal["unknown", "inserting", "retracting", "none"]


@dataclass(frozen=True)
class Anchor:
    """How the rod's reference pose is obtained.

    ``mode="free"`` estimates an anchor position and tangent jointly with the forces
    (no registration needed). ``mode="known"`` fixes position and tangent of the
    node at ``at`` ("base" or "tip").
    """

    mode: Literal["free", "known"] = "free"
    at: Literal["base", "tip"] = "base"
    position_mm: np.ndarray | None = None  # (d,) mm
    tangent: np.ndarray | None = None  # (d,) unit, pointing tip -> base


@dataclass(frozen=True)
class Contacts:
    """Contact hypotheses: known positions, or the limits of a search."""

    known_positions_mm: tuple[float, ...] | None = None
    max_forces: int = 2
    min_forces: int = 1
    min_spacing_mm: float = 10.0
    search_range_mm: tuple[float, float] | None = None  # None: tip to 10 mm short of the base
    grid_spacing_mm: float = 1.0


@dataclass(frozen=True)
class Friction:
    """Coulomb friction bound ``|F_t| <= coefficient * |F_n|`` and the sliding direction.

    ``coefficient=None`` means no bound on the tangential part (not recommended:
    tangential parts are nearly unobservable from shape).
    """

    coefficient: float | None = 0.3
    sliding: Sliding = "unknown"


@dataclass(frozen=True)
class Smoothing:
    """Centerline preprocessing: Savitzky–Golay smoothing window (mm) and order.

    ``window_mm=None`` chooses the window from the noise estimated on the points
    (see :func:`rodforce.solver.model.preprocess.auto_window_mm`).
    """

    method: Literal["savgol", "none"] = "savgol"
    window_mm: float | None = None
    polyorder: int = 3


KERNELS = ("squared_exponential", "matern52", "matern32")
"""Correlated kernels a request may name (``white`` names none)."""
MIN_LENGTH_MM, MAX_LENGTH_MM = 0.5, 1000.0
"""Range of a correlation length a request may give (mm)."""


@dataclass(frozen=True)
class NoiseModel:
    """The error model a frame was fitted under (``fit.error_model`` in a reply).

    Attributes
    ----------
    kernel : str
        ``white`` or one of :data:`KERNELS`.
    white_mm : float
        σ_w, RMS of the white part per coordinate (mm).
    correlated_mm : float
        σ_c, RMS of the correlated part per coordinate (mm); 0 for ``white``.
    correlation_length_mm : float or None
        ℓ of the kernel (mm); None for ``white``.
    source : str
        ``points`` (white noise of the points' model-free σ, the default), ``estimated``
        (REML on the frame) or ``request``.
    lr_statistic : float or None
        2 Δ log L (REML) of the correlated model against white noise, when estimated.
    """

    kernel: str
    white_mm: float
    correlated_mm: float = 0.0
    correlation_length_mm: float | None = None
    source: str = "estimated"
    lr_statistic: float | None = None

    @property
    def correlated(self) -> bool:
        return self.kernel != "white" and self.correlated_mm > 0.0

    def to_dict(self) -> dict:
        out = {"kernel": self.kernel, "white_mm": float(f"{self.white_mm:.6g}"),
               "correlated_mm": float(f"{self.correlated_mm:.6g}"),
               "correlation_length_mm": None if self.correlation_length_mm is None
               else float(f"{self.correlation_length_mm:.6g}"),
               "source": self.source}
        if self.lr_statistic is not None:
            out["lr_statistic"] = float(f"{self.lr_statistic:.6g}")
        return out

    def to_request(self) -> dict:
        """This model as a ``Problem.error_model`` that states it (keeping its source)."""
        return {"kernel": self.kernel, "white_mm": self.white_mm,
                "correlated_mm": self.correlated_mm,
                "correlation_length_mm": self.correlation_length_mm, "source": self.source}

    @classmethod
    def from_request(cls, kernel: str, white_mm: float, correlated_mm: float = 0.0,
                     correlation_length_mm: float | None = None) -> NoiseModel:
        """A stated error model, checked (fields of ``centerline.error_model``).

        Raises
        ------
        InputError
            A kernel not known, a negative RMS, or a correlated part without a length in
            [:data:`MIN_LENGTH_MM`, :data:`MAX_LENGTH_MM`].
        """
        field = "centerline.error_model"
        if kernel != "white" and kernel not in KERNELS:
            raise InputError(f"{field}.kernel", f"must be white or one of {', '.join(KERNELS)}, "
                                                f"got {kernel!r}")
        for name, v in (("white_mm", white_mm), ("correlated_mm", correlated_mm)):
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"{field}.{name}", f"must be a finite number >= 0 mm, got {v}")
        if kernel == "white" or correlated_mm == 0:
            return cls("white", float(white_mm), 0.0, None, "request")
        ell = correlation_length_mm
        if ell is None or not (np.isfinite(ell) and MIN_LENGTH_MM <= ell <= MAX_LENGTH_MM):
            raise InputError(f"{field}.correlation_length_mm",
                             f"must be within {MIN_LENGTH_MM}–{MAX_LENGTH_MM} mm with a "
                             f"correlated part, got {ell}")
        return cls(kernel, float(white_mm), float(correlated_mm), float(ell), "request")



@dataclass(frozen=True)
class Problem:
    """One frame to estimate.

    Attributes
    ----------
    points_mm : ndarray, shape (n, d)
        Measured centerline in mm, d in {2, 3}, in the order ``order`` says (by default
        from the distal tip to the base).
    stiffness_table : ndarray, shape (m, 2)
        ``[s_mm, EI_Nmm2]`` rows, piecewise linear in s (m = 1: constant).
    rest_points_mm : ndarray, shape (r, d) or None
        Unloaded rest shape, tip to base; None for a straight instrument.
    """

    points_mm: np.ndarray
    stiffness_table: np.ndarray
    rest_points_mm: np.ndarray | None = None
    order: Literal["tip_to_base", "base_to_tip", "auto"] = "tip_to_base"
    instrument_length_mm: float | None = None
    """The instrument's length (mm), when known: a longer centerline is refused."""
    """How ``points_mm`` are ordered; ``auto``: decided from the data
    (:func:`rodforce.solver.methods.estimate.orient`)."""
    anchor: Anchor = field(default_factory=Anchor)
    contacts: Contacts = field(default_factory=Contacts)
    friction: Friction = field(default_factory=Friction)
    smoothing: Smoothing = field(default_factory=Smoothing)
    method: Method = "auto"
    solver: str | None = None
    time_limit_ms: float | None = None
    relinearize_iterations: int = 25
    error_model: dict | None = None
    """The centerline's error as the request states it (``centerline.error_model``:
    ``kernel``, ``white_mm``, ``correlated_mm``, ``correlation_length_mm``; see
    :class:`rodforce.solver.model.noise_model.NoiseModel`), or ``{"kernel": "estimate"}``
    to estimate it from the frame; None: white noise of the points' model-free σ."""
    max_grid_candidates: int | None = None
    """A deployment's cap on the search grid (the library's own cap is
    :data:`rodforce.solver.model.grid.MAX_CANDIDATES`); exceeding it raises
    :class:`rodforce.errors.LimitExceeded`."""

    def validate(self) -> None:
        """Check every number of the problem; raise :class:`rodforce.errors.InputError`
        naming the field (the same checks and messages as the HTTP schemas)."""
        from rodforce.solver import checks

        checks.check_points_mm(self.points_mm, "centerline.points")
        checks.check_length(self.points_mm, self.instrument_length_mm)
        dim = np.shape(self.points_mm)[1]
        checks.check_stiffness(self.stiffness_table)
        if self.rest_points_mm is not None:
            checks.check_points_mm(self.rest_points_mm, "instrument.rest_shape.points",
                                   min_points=3)
            if np.shape(self.rest_points_mm)[1] != dim:
                raise InputError("instrument.rest_shape.points",
                                 f"need {dim} coordinates per point")
        a, c, f = self.anchor, self.contacts, self.friction
        checks.check_anchor(a.mode, a.position_mm, a.tangent, dim)
        checks.check_contacts(c.known_positions_mm, c.min_forces, c.max_forces,
                              c.min_spacing_mm, c.search_range_mm, c.grid_spacing_mm)
        if self.order not in ("tip_to_base", "base_to_tip", "auto"):
            raise InputError("centerline.order", f"must be tip_to_base, base_to_tip or auto, "
                                                 f"got {self.order!r}")
        if self.method not in METHOD_NAMES:
            raise InputError("method", f"unknown method {self.method!r} "
                                       f"({', '.join(METHOD_NAMES)})")
        checks.check_solver(self.solver)
        if self.error_model is not None:
            self.stated_noise()
        if self.method == "known" and not c.known_positions_mm:
            raise InputError("contacts.known_positions_mm", "method 'known' needs positions")
        if f.coefficient is not None and not (np.isfinite(f.coefficient)
                                              and 0 <= f.coefficient <= 2):
            raise InputError("friction.coefficient", f"must be 0 to 2, got {f.coefficient}")
        if f.sliding not in ("unknown", "inserting", "retracting", "none"):
            raise InputError("friction.sliding", f"unknown value {f.sliding!r}")
        if self.time_limit_ms is not None and not (np.isfinite(self.time_limit_ms)
                                                   and self.time_limit_ms > 0):
            raise InputError("time_limit_ms", f"must be > 0, got {self.time_limit_ms}")

    def stated_noise(self):
        """The request's error model as a checked
        :class:`rodforce.solver.model.noise_model.NoiseModel`, ``"estimate"`` when the
        request asks for it to be estimated, or None (white noise of the points' own
        model-free σ)."""
        if self.error_model is None:
            return None
        em = dict(self.error_model)
        # ``source`` is set by the library, not by requests (their schema has no such
        # field): a recording's pooled estimate stated on its frames.
        source = em.pop("source", "request")
        unknown = set(em) - {"kernel", "white_mm", "correlated_mm", "correlation_length_mm"}
        if unknown or source not in ("request", "estimated"):
            raise InputError("centerline.error_model", f"unknown fields {sorted(unknown)}")
        if em.get("kernel") == "estimate":
            return "estimate"
        if "kernel" not in em or em.get("white_mm") is None:
            raise InputError("centerline.error_model", "needs kernel and white_mm (or "
                             "kernel 'estimate')")
        stated = NoiseModel.from_request(str(em["kernel"]), float(em["white_mm"]),
                                         float(em.get("correlated_mm") or 0.0),
                                         em.get("correlation_length_mm"))
        return stated if source == "request" else replace(stated, source=source)


@dataclass
class Force:
    """One estimated contact force (the surroundings acting on the instrument)."""

    s_mm: float
    position_mm: np.ndarray  # (d,)
    force_mN: np.ndarray  # (d,)
    normal_mN: float  # 2D: signed along n = R(+90°) t; 3D: magnitude of the normal part
    tangential_mN: float  # F . t, t pointing tip -> base
    ci95_mN: float  # half-width of the 95 % interval of the magnitude
    ci95_range_mN: tuple[float, float] | None = None  # the interval itself [lo, hi]
    # 95 % interval [lo, hi] of s_mm (mm) when the position was estimated, else None
    s_ci95_range_mm: tuple[float, float] | None = None
    # Sequences: the contact this force belongs to, the same id in every frame it is seen
    track_id: int | None = None

    @property
    def identifiable(self) -> bool | None:
        """Whether the data pin the magnitude down to within its own size: the 95 %
        interval excludes 0 and is no wider than the magnitude (None without one)."""
        if self.ci95_range_mN is None or not np.all(np.isfinite(self.ci95_range_mN)):
            return None
        lo, hi = self.ci95_range_mN
        return bool(lo > 0.0 and hi - lo <= self.magnitude_mN)

    @property
    def magnitude_mN(self) -> float:
        return float(np.linalg.norm(self.force_mN))

    def to_dict(self, scale_mN: float | None = None) -> dict:
        """The reply's force entry; force values below 1e-9 of ``scale_mN`` (default:
        this force's magnitude) are 0, every number has :data:`SIGNIFICANT_DIGITS`."""
        sc = self.magnitude_mN if scale_mN is None else scale_mN

        def f(v) -> float:
            return _number(v, sc)

        out = {
            "s_mm": _number(self.s_mm),
            "position_mm": [_number(v) for v in self.position_mm],
            "force_mN": [f(v) for v in self.force_mN],
            "magnitude_mN": f(self.magnitude_mN),
            "normal_mN": f(self.normal_mN),
            "tangential_mN": f(self.tangential_mN),
            "ci95_mN": f(self.ci95_mN),
            "ci95_range_mN": None if self.ci95_range_mN is None
            else [f(v) for v in self.ci95_range_mN],
            "s_ci95_range_mm": None if self.s_ci95_range_mm is None
            else [_number(v) for v in self.s_ci95_range_mm],
            "identifiable": self.identifiable,
        }
        if self.track_id is not None:
            out["track_id"] = int(self.track_id)
        return out


SIGNIFICANT_DIGITS = 10
"""Digits a reply's numbers keep: below the precision of any solve (relative 5e-11)."""


def _number(value: float, scale: float | None = None) -> float:
    """``value`` to :data:`SIGNIFICANT_DIGITS` digits, and 0 below 1e-9 of ``scale``
    (a tangential part of 5e-14 mN beside 70 mN is rounding, not a force)."""
    v = float(value)
    if not math.isfinite(v):  # math's, not numpy's: ~330 numbers a reply
        return v
    if scale is not None and abs(v) < 1e-9 * abs(scale):
        return 0.0
    return float(f"{v:.{SIGNIFICANT_DIGITS}g}")


_NUMBER_FORMAT = f"%.{SIGNIFICANT_DIGITS}g"  # as _number's f"{v:.{SIGNIFICANT_DIGITS}g}"


def _numbers(values: np.ndarray) -> list[float]:
    """:func:`_number` of every value of an array (flattened), without a scale: the same
    floats, at a fraction of the cost (the fitted shape's 303 numbers).

    All the values are formatted by one ``%`` operation (the format :func:`_number` uses)
    and read back by one ``json.loads``, which reads each number as ``float`` does; an
    array with a non-finite value (which JSON cannot spell) goes one by one.
    """
    a = np.asarray(values, dtype=float).ravel()
    vals = a.tolist()
    if not np.isfinite(a).all():
        return [_number(v) for v in vals]
    # parse_int: "100000" (1e5 to 10 digits) is read as the float it is.
    text = ",".join([_NUMBER_FORMAT] * len(vals)) % tuple(vals)
    return json.loads(f"[{text}]", parse_int=float)


@dataclass
class Result:
    """What every method returns."""

    forces: list[Force]
    rms_residual_mm: float
    max_residual_mm: float
    method: str
    backend: str
    status: str  # "optimal" | "time_limit" | "inaccurate" | "failed" | ...
    time_ms: float
    iterations: int = 0
    certificate: dict | None = None
    constraint_violation: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    fitted_points_mm: np.ndarray | None = None  # (n, d) model shape, tip to base
    s_nodes_mm: np.ndarray | None = None  # (n,)
    noise_sigma_mm: float | None = None
    point_noise_mm: float | None = None  # model-free noise seen in the points (mm)
    point_order: str | None = None  # the order the input points were taken in
    point_order_source: str | None = None  # "request" or "data"
    # A sequence frame answered by the single-frame fallback: {"method", "reason", "kind"}.
    fallback: dict | None = None
    # A frame of a sequence that could not be solved: its error entry (library replies).
    error: dict | None = None
    # The error model the fit used (NoiseModel.to_dict()): fit.error_model in a reply.
    error_model: dict | None = None

    SHAPE_POINTS = 101

    def _shape(self) -> dict:
        """The fitted shape for drawing: at most :attr:`SHAPE_POINTS` of the fitted points
        (mm, the input's frame), evenly spaced in s from the tip, with their s (mm)."""
        if self.fitted_points_mm is None or self.s_nodes_mm is None:
            return {}
        n = len(self.s_nodes_mm)
        idx = np.unique(np.linspace(0, n - 1, min(n, self.SHAPE_POINTS)).round().astype(int))
        points = self.fitted_points_mm[idx]
        flat = _numbers(points)
        d = points.shape[1]
        return {"shape_mm": [flat[i:i + d] for i in range(0, len(flat), d)],
                "shape_s_mm": _numbers(self.s_nodes_mm[idx])}

    def to_dict(self) -> dict:
        """The reply (``EstimateResponse``): numbers rounded by :func:`_number`, force
        values below 1e-9 of the largest force set to 0."""
        scale = max((f.magnitude_mN for f in self.forces), default=0.0)
        solver = {
            "method": self.method,
            "backend": self.backend,
            "status": self.status,
            "time_ms": round(float(self.time_ms), 3),
            "iterations": int(self.iterations),
        }
        if self.certificate is not None:
            solver["certificate"] = self.certificate
        if self.fallback is not None:
            solver["fallback"] = dict(self.fallback)
        if self.constraint_violation:
            solver["constraint_violation"] = {
                k: _number(v, scale if k in ("friction", "sliding") else 1.0)
                for k, v in self.constraint_violation.items()
            }
        return {
            "forces": [f.to_dict(scale) for f in self.forces],
            "fit": {
                "rms_residual_mm": _number(self.rms_residual_mm),
                "max_residual_mm": _number(self.max_residual_mm),
                "noise_sigma_mm": None if self.noise_sigma_mm is None
                else _number(self.noise_sigma_mm),
                "point_noise_mm": None if self.point_noise_mm is None
                else _number(self.point_noise_mm),
                "point_order": self.point_order,
                "point_order_source": self.point_order_source,
                "error_model": dict(self.error_model) if self.error_model else None,
                **self._shape(),
            },
            "solver": solver,
            "warnings": list(self.warnings),
        }
