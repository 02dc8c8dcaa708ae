"""Request and response schemas shared by the HTTP routes and the CLI (pydantic v2).

Validation lives here so that every bad input is rejected with a message that
names the field; :meth:`EstimateRequest.to_problem` turns a valid request into the
solver's plain :class:`rodforce.solver.problem.Problem`.
"""

from __future__ import annotations

import itertools
import math
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    SkipValidation,
    field_validator,
    model_validator,
)

from rodforce.app.slicer import SlicerMarkups, curve_points_lps_mm
from rodforce.errors import InputError
from rodforce.solver import checks
from rodforce.solver import problem as sp
from rodforce.solver.model.preprocess import to_tip_to_base_mm
from rodforce.solver.problem import NoiseModel

# Numbers must be JSON numbers: "1.5" as a string is refused, not converted.
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Count = Annotated[int, Field(strict=True)]
# The numeric limits are the solver's (rodforce.solver.checks), shared with the library.
COORD_LIMIT = checks.COORD_LIMIT_MM
Coord = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-COORD_LIMIT, le=COORD_LIMIT)]
MIN_LENGTH_MM = checks.MIN_LENGTH_MM
EI_RANGE = checks.EI_RANGE_NMM2
MAX_KNOWN_CONTACTS = checks.MAX_KNOWN_CONTACTS


EI_REQUIRED = ("required: every force scales with the bending stiffness EI (N·mm²), so no "
               "default is assumed; e.g. about 600 for a stiff 0.035\" guidewire (typical "
               "values: docs/service.md, 'Bending stiffness')")


MISSING = {("instrument",): ("instrument.bending_stiffness_Nmm2", EI_REQUIRED),
           ("instrument", "bending_stiffness_Nmm2"): ("instrument.bending_stiffness_Nmm2",
                                                      EI_REQUIRED)}
"""Required fields whose "Field required" should say why: pydantic location -> (field,
message)."""


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _check_points(points: list[list[float]], field: str, min_points: int = 8) -> None:
    if len(points) < min_points:
        raise InputError(field, f"need at least {min_points} points, got {len(points)}")
    dims = set(map(len, points))
    if len(dims) != 1 or dims.pop() not in (2, 3):
        raise InputError(field, "every point must have 2 or 3 coordinates, all the same")


def _as_array(points: list[list[float]]) -> np.ndarray:
    """``np.asarray(points, dtype=float)`` of points checked by :func:`_check_points` (all
    of one length), without numpy's inspection of nested lists: 0.02 instead of 0.15 ms
    for 532 points."""
    n, d = len(points), len(points[0])
    flat = np.fromiter(itertools.chain.from_iterable(points), dtype=float, count=n * d)
    return flat.reshape(n, d)


class ErrorModelIn(Strict):
    """A stated centerline error model (docs/method.md, "The error model")."""

    kernel: Literal["estimate", "white", "squared_exponential", "matern52",
                    "matern32"] = Field(
        ..., description="'estimate': estimated from the frame by REML (no other field); "
        "else the kernel of the correlated part along s: k(τ) = σ_c² exp(−τ²/(2ℓ²)) for "
        "squared_exponential; the Matérn kernels of smoothness 5/2 and 3/2 with length ℓ")
    white_mm: Finite | None = Field(None, ge=0, le=10, description="σ_w: RMS per "
                                    "coordinate of the white part (mm); required unless "
                                    "kernel is 'estimate'")
    correlated_mm: Finite = Field(0.0, ge=0, le=10, description="σ_c: RMS per coordinate "
                                  "of the correlated part (mm)")
    correlation_length_mm: Finite | None = Field(
        None, ge=0.5, le=1000, description="ℓ (mm); required with a correlated part. A "
        "Gaussian smoothing of standard deviation g gives a squared exponential of ℓ = √2 g")

    @model_validator(mode="after")
    def _valid(self) -> ErrorModelIn:
        self.stated()
        return self

    def stated(self) -> dict:
        """The checked model as the solver's ``Problem.error_model``."""
        out = self.model_dump()
        if out["kernel"] == "estimate":
            return {"kernel": "estimate"}
        if out["white_mm"] is None:
            raise InputError("centerline.error_model.white_mm",
                             "required unless kernel is 'estimate'")
        NoiseModel.from_request(out["kernel"], out["white_mm"], out["correlated_mm"],
                                out["correlation_length_mm"])
        return out


class Centerline(Strict):
    points: list[list[Coord]] | None = Field(
        None, description="Centerline points, 2D [[x, y], ...] or 3D [[x, y, z], ...]"
    )
    slicer_markups: SlicerMarkups | None = Field(
        None,
        description="Instead of points: a whole 3D Slicer .mrk.json document; its first "
        "'Curve' markup is used, converted to LPS mm",
    )
    order: Literal["auto", "tip_to_base", "base_to_tip"] = Field(
        "auto", description="Which end is the tip; 'auto' decides from the data and says so "
        "in fit.point_order (and in warnings when it read the points from the last)")
    units: Literal["mm", "px"] = "mm"
    pixel_spacing_mm: Finite | None = Field(
        None, gt=0, le=100, description="mm per pixel (units=px)"
    )
    error_model: ErrorModelIn | None = Field(
        None, description="The centerline's error when it is known (white noise plus a "
        "correlated part along the arclength); omitted: estimated from the frame and "
        "reported in fit.error_model")
    _points: list[list[float]] = PrivateAttr(default_factory=list)
    _array: np.ndarray | None = PrivateAttr(default=None)  # _points as an (n, d) array
    _warnings: list[str] = PrivateAttr(default_factory=list)

    @model_validator(mode="after")
    def _valid(self) -> Centerline:
        if (self.points is None) == (self.slicer_markups is None):
            raise InputError("centerline", "give exactly one of 'points' or 'slicer_markups'")
        if self.slicer_markups is not None:
            if self.units != "mm" or self.pixel_spacing_mm is not None:
                raise InputError(
                    "centerline.units", "not used with slicer_markups (the file's "
                    "coordinateUnits apply)"
                )
            self._points, self._warnings = curve_points_lps_mm(self.slicer_markups)
            field = "centerline.slicer_markups"
        else:
            self._points, field = self.points, "centerline.points"
        _check_points(self._points, field)
        if self.units == "px" and self.pixel_spacing_mm is None:
            raise InputError("centerline.pixel_spacing_mm", "required when units is 'px'")
        scale = self.pixel_spacing_mm if self.units == "px" else 1.0
        self._array = _as_array(self._points)
        checks.check_points_mm(self._array * scale, field)
        return self

    @property
    def dim(self) -> int:
        return len(self._points[0])

    @property
    def n_points(self) -> int:
        return len(self._points)

    @property
    def input_warnings(self) -> list[str]:
        """Notes about the input itself (e.g. skipped Slicer control points)."""
        return list(self._warnings)

    def points_mm(self) -> np.ndarray:
        """The points in mm, in the order sent (``order`` goes to the Problem)."""
        p = np.asarray(self._points, dtype=float) if self._array is None else self._array.copy()
        return to_tip_to_base_mm(p, "tip_to_base", self.units, self.pixel_spacing_mm)


class RestShape(Strict):
    points: list[list[Coord]]
    order: Literal["tip_to_base", "base_to_tip"] = "tip_to_base"

    @model_validator(mode="after")
    def _valid(self) -> RestShape:
        _check_points(self.points, "instrument.rest_shape.points", min_points=3)
        return self


class Instrument(Strict):
    bending_stiffness_Nmm2: Finite | list[list[Finite]] = Field(
        ..., description="Required: EI in N·mm², or [[s_mm, EI_Nmm2], ...] piecewise linear "
        "from the tip. Every force scales with it (typical values: docs/service.md)",
    )
    length_mm: Finite | None = Field(
        None, gt=0, le=5000,
        description="Optional: the instrument's length (mm); a longer centerline is refused "
        "(coordinates in pixels sent as mm)",
    )
    rest_shape: RestShape | None = None

    @field_validator("bending_stiffness_Nmm2")
    @classmethod
    def _stiffness(cls, v):
        checks.check_stiffness(v)
        return v

    def table(self) -> np.ndarray:
        v = self.bending_stiffness_Nmm2
        if isinstance(v, float | int):
            return np.array([[0.0, float(v)]])
        return np.asarray(v, dtype=float)


class Anchor(Strict):
    mode: Literal["free", "known"] = "free"
    at: Literal["base", "tip"] = "base"
    position_mm: list[Coord] | None = None
    tangent: list[Finite] | None = None

    @model_validator(mode="after")
    def _valid(self) -> Anchor:
        if self.mode == "known":
            if self.position_mm is None or self.tangent is None:
                raise InputError("anchor", "mode 'known' needs position_mm and tangent")
            if math.hypot(*self.tangent) == 0:
                raise InputError("anchor.tangent", "must not be zero")
        return self


class Contacts(Strict):
    known_positions_mm: list[Finite] | None = Field(
        None,
        max_length=MAX_KNOWN_CONTACTS,
        description="Contact arclengths from the tip (mm): method 'known'",
    )
    max_forces: Count = Field(2, ge=1, le=3)
    min_forces: Count = Field(1, ge=0, le=3)
    min_spacing_mm: Finite = Field(10.0, ge=0)
    search_range_mm: list[Finite] | None = Field(
        None, description="[s_min, s_max] from the tip; default tip to 10 mm short of the base"
    )
    grid_spacing_mm: Finite = Field(1.0, gt=0)

    @model_validator(mode="after")
    def _valid(self) -> Contacts:
        checks.check_contacts(self.known_positions_mm, self.min_forces, self.max_forces,
                              self.min_spacing_mm, self.search_range_mm, self.grid_spacing_mm)
        return self


class Friction(Strict):
    coefficient: Finite | None = Field(0.3, ge=0, le=2.0)
    sliding: Literal["unknown", "inserting", "retracting", "none"] = "unknown"


class Smoothing(Strict):
    method: Literal["savgol", "none"] = "savgol"
    window_mm: Finite | None = Field(
        None, ge=0, le=100,
        description="Savitzky–Golay window (mm); null chooses it from the estimated noise",
    )
    polyorder: Count = Field(3, ge=1, le=5)


class FrameSettings(Strict):
    """What a frame is solved with; shared by one request and by every frame of a batch."""

    instrument: Instrument = Field(..., description="Required: the instrument's stiffness")
    anchor: Anchor = Field(default_factory=Anchor)
    contacts: Contacts = Field(default_factory=Contacts)
    friction: Friction = Field(default_factory=Friction)
    smoothing: Smoothing = Field(default_factory=Smoothing)
    method: sp.Method = "auto"
    solver: str | None = Field(None, description="Backend for the convex method, e.g. 'clarabel'")
    time_limit_ms: Finite | None = Field(None, gt=0, description="Per frame")

    @model_validator(mode="before")
    @classmethod
    def _plain_mistakes(cls, data):
        """A Slicer document posted as the body: its field errors would not say what to do."""
        if not isinstance(data, dict):
            return data
        if "markups" in data and "centerline" not in data:
            raise InputError("body", "this is a 3D Slicer markups document; send it inside a "
                             "request: {\"centerline\": {\"slicer_markups\": <the document>}, "
                             "\"instrument\": {\"bending_stiffness_Nmm2\": <EI>}}")
        return data


class EstimateRequest(FrameSettings):
    centerline: Centerline

    @model_validator(mode="after")
    def _valid(self) -> EstimateRequest:
        dim = self.centerline.dim
        a = self.anchor
        if a.mode == "known":
            if len(a.position_mm) != dim or len(a.tangent) != dim:
                raise InputError("anchor", f"position_mm and tangent need {dim} coordinates")
        rs = self.instrument.rest_shape
        if rs is not None and len(rs.points[0]) != dim:
            raise InputError("instrument.rest_shape.points", f"need {dim} coordinates per point")
        if rs is not None and self.centerline.units == "px":
            big = max(abs(v) for pt in rs.points for v in pt) * self.centerline.pixel_spacing_mm
            if big > COORD_LIMIT:
                raise InputError("instrument.rest_shape.points", f"coordinates must lie within "
                                 f"±{COORD_LIMIT:g} mm (largest {big:.3g} mm)")
        if self.method == "known" and not self.contacts.known_positions_mm:
            raise InputError("contacts.known_positions_mm", "method 'known' needs positions")
        return self

    def to_problem(self) -> sp.Problem:
        rs = self.instrument.rest_shape
        rest = None
        if rs is not None:
            rest = np.asarray(rs.points, dtype=float)
            rest = rest[::-1] if rs.order == "base_to_tip" else rest
            if self.centerline.units == "px":
                rest = rest * self.centerline.pixel_spacing_mm
        a, c = self.anchor, self.contacts
        return sp.Problem(
            points_mm=self.centerline.points_mm(),
            order=self.centerline.order,
            error_model=None if self.centerline.error_model is None
            else self.centerline.error_model.stated(),
            instrument_length_mm=self.instrument.length_mm,
            stiffness_table=self.instrument.table(),
            rest_points_mm=rest,
            anchor=sp.Anchor(
                mode=a.mode,
                at=a.at,
                position_mm=None if a.position_mm is None else np.asarray(a.position_mm, float),
                tangent=None if a.tangent is None else np.asarray(a.tangent, float),
            ),
            contacts=sp.Contacts(
                known_positions_mm=None if c.known_positions_mm is None
                else tuple(c.known_positions_mm),
                max_forces=c.max_forces,
                min_forces=c.min_forces,
                min_spacing_mm=c.min_spacing_mm,
                search_range_mm=None if c.search_range_mm is None else tuple(c.search_range_mm),
                grid_spacing_mm=c.grid_spacing_mm,
            ),
            friction=sp.Friction(self.friction.coefficient, self.friction.sliding),
            smoothing=sp.Smoothing(
                self.smoothing.method, self.smoothing.window_mm, self.smoothing.polyorder
            ),
            method=self.method,
            solver=self.solver,
            time_limit_ms=self.time_limit_ms,
        )


class ForceOut(BaseModel):
    """One contact force: the surroundings acting on the instrument."""

    s_mm: float = Field(..., description="Arclength of the contact from the tip (mm)")
    position_mm: list[float] = Field(..., description="Contact point on the fitted shape "
                                     "(mm, the input's frame), d values")
    force_mN: list[float] = Field(..., description="Force vector (mN, the input's frame)")
    magnitude_mN: float = Field(..., description="|force_mN| (mN)")
    normal_mN: float = Field(..., description="Normal part (mN): 2D signed along "
                             "n = R(+90°) t, 3D its magnitude")
    tangential_mN: float = Field(..., description="Tangential part F·t (mN), t pointing "
                                 "from the tip towards the base")
    ci95_mN: float = Field(..., description="Larger half-width of ci95_range_mN (mN)")
    ci95_range_mN: list[float] | None = Field(
        None, description="95 % interval [lo, hi] of the magnitude (mN): the range of |F| "
        "over the profile-likelihood set with friction (positions profiled out when they "
        "were estimated), widened by the model's own error and, where the data contradict "
        "the friction rule, holding the answer without it")
    identifiable: bool | None = Field(
        None, description="false when the data do not pin the magnitude down to within "
        "its own size (ci95_range_mN reaches 0 or is wider than magnitude_mN): a force "
        "of undetermined size here, e.g. one of two forces pushing along the same line")
    s_ci95_range_mm: list[float] | None = Field(
        None, description="95 % interval [lo, hi] of s_mm (mm) when the position was "
        "estimated (convex, paper, global); null for known positions")
    track_id: int | None = Field(
        None, description="Sequences: the contact's id, the same in every frame it is seen "
        "in (null for single frames)")


class FitOut(BaseModel):
    rms_residual_mm: float = Field(..., description="RMS distance of the points from the "
                                   "fitted shape (mm)")
    max_residual_mm: float
    noise_sigma_mm: float | None = Field(
        None, description="Residual per coordinate (mm): the noise the intervals assume")
    point_noise_mm: float | None = Field(
        None, description="Point-to-point noise seen in the centerline itself, model-free "
        "(mm, at least 0.01)")
    point_order: Literal["tip_to_base", "base_to_tip"] | None = Field(
        None, description="The order the input points were taken in (first point the tip, "
        "or the last)")
    point_order_source: Literal["request", "data"] | None = Field(
        None, description="'request': centerline.order said so; 'data': order auto decided")
    error_model: dict | None = Field(
        None, description="The error model the fit used: {kernel, white_mm, correlated_mm, "
        "correlation_length_mm, source: 'points' | 'estimated' | 'request', lr_statistic}")
    shape_mm: list[list[float]] | None = Field(
        None, description="The fitted shape, for drawing: up to 101 points (mm, the input's "
        "frame) from the tip to the base")
    shape_s_mm: list[float] | None = Field(None, description="Arclength of each shape_mm point "
                                           "from the tip (mm)")


class SolverOut(BaseModel):
    model_config = ConfigDict(extra="allow")
    method: str
    backend: str
    status: str
    time_ms: float
    iterations: int = 0
    certificate: dict | None = None
    fallback: dict | None = Field(None, description="Set when a sequence frame's pooled "
                                  "search ran out of time_limit_ms or failed and the frame "
                                  "was solved alone: {method, reason, kind}")
    constraint_violation: dict[str, float] | None = None


class EstimateResponse(BaseModel):
    forces: list[ForceOut]
    fit: FitOut
    solver: SolverOut
    warnings: list[str]


# ------------------------------------------------------------------ errors (HTTP)


class FieldError(BaseModel):
    field: str = Field(..., description="Path of the offending field, e.g. centerline.points")
    message: str
    type: str = "value_error"


class ErrorResponse(BaseModel):
    """Body of every 4xx/5xx reply."""

    error: str = Field(..., description="invalid_request, unauthorized, payload_too_large, ...")
    message: str = Field(..., description="One line naming the field and the problem")
    errors: list[FieldError] = Field(default_factory=list)
    request_id: str | None = None


# ------------------------------------------------------------------ batch


class BatchFrame(Strict):
    """One frame of a batch: its centerline, and optionally what changes per frame."""

    id: str | int | None = Field(None, description="Client's frame id, echoed in the result")
    centerline: Centerline
    anchor: Anchor | None = Field(None, description="Overrides the batch's anchor")
    contacts: Contacts | None = Field(None, description="Overrides the batch's contacts")
    friction: Friction | None = Field(None, description="Overrides the batch's friction")


class BatchRequest(FrameSettings):
    """Frames of one instrument (a recorded run); shared settings apply to every frame.

    Frames are validated one by one, so a bad frame gets its own error entry and the
    others are still solved.
    """

    frames: list[SkipValidation[BatchFrame]] = Field(..., min_length=1)

    def frame_request(self, index: int) -> tuple[str | int | None, EstimateRequest]:
        """Validate frame ``index`` into a full request (raises ValidationError/ValueError)."""
        frame = BatchFrame.model_validate(self.frames[index])
        req = EstimateRequest(
            centerline=frame.centerline,
            instrument=self.instrument,
            anchor=frame.anchor or self.anchor,
            contacts=frame.contacts or self.contacts,
            friction=frame.friction or self.friction,
            smoothing=self.smoothing,
            method=self.method,
            solver=self.solver,
            time_limit_ms=self.time_limit_ms,
        )
        return frame.id, req


class BatchItem(BaseModel):
    index: int
    id: str | int | None = None
    ok: bool
    result: EstimateResponse | None = None
    error: ErrorResponse | None = None


class BatchResponse(BaseModel):
    results: list[BatchItem] = Field(..., description="One entry per frame, in request order")
    succeeded: int
    failed: int
    time_ms: float


# ------------------------------------------------------------------ simulate


class SimRod(Strict):
    """``rod`` of :func:`rodforce.solver.simulate.rod.simulate_from_dict` (clamped at the base)."""

    # Cost grows with the rod's collocation domains (one per 40 mm, per load, per row).
    length_mm: Finite = Field(200.0, gt=0, le=5000)
    bending_stiffness_Nmm2: Finite | Annotated[list[list[Finite]], Field(max_length=100)] = Field(
        600.0, description="EI (N·mm²) or [[s_mm, EI], ...], sorted; a repeated s is a jump"
    )
    dim: Literal[2, 3] | None = Field(None, description="Default 2, or 3 if base vectors are 3D")
    base_position_mm: list[Coord] | None = Field(None, description="Clamp position; origin")
    base_tangent: list[Finite] | None = Field(None, description="t at the base (tip->base); +x")
    rest_curvature_per_mm: list[list[Finite]] | None = Field(
        None, max_length=100,
        description="2D [[s, k], ...] or 3D [[s, k1, k2], ...] (1/mm); null: straight",
    )
    base_normal: list[Finite] | None = Field(None, description="3D: Bishop d1 at the base")

    @field_validator("bending_stiffness_Nmm2")
    @classmethod
    def _ei(cls, v):
        lo, hi = EI_RANGE
        values = [v] if isinstance(v, float | int) else [r[1] for r in v if len(r) == 2]
        if any(not lo <= e <= hi for e in values):
            raise InputError(
                "rod.bending_stiffness_Nmm2", f"every EI must be between {lo:g} and {hi:g} N·mm²"
            )
        return v


# 100 N: far beyond any contact force on an instrument; bounds the continuation's work.
LoadMN = Annotated[float, Field(allow_inf_nan=False, ge=-1e5, le=1e5)]


class SimLoad(Strict):
    """One point load; ``contact`` loads follow the deformed rod, ``dead`` ones do not."""

    s_mm: Finite = Field(..., ge=0, description="Arclength from the tip, < length_mm")
    kind: Literal["dead", "contact"] = "contact"
    force_mN: list[LoadMN] | None = Field(None, description="Dead load vector (mN)")
    normal_mN: LoadMN = 0.0
    tangential_mN: LoadMN = 0.0
    normal_direction: list[Finite] | None = Field(None, description="3D contact: normal hint")


class SimulateRequest(Strict):
    """Body of ``POST /v1/simulate`` (the spec of ``simulate_from_dict``)."""

    rod: SimRod = Field(default_factory=SimRod)
    loads: list[SimLoad] = Field(default_factory=list)
    n_nodes: int = Field(532, ge=2, description="Output samples, uniform in s")
    tol: Finite = Field(1e-10, ge=1e-14, le=1e-3, description="Newton tolerance")
    time_limit_ms: Finite | None = Field(
        None, gt=0, description="Stop the simulation after this long (capped by the server)"
    )

    def to_spec(self) -> dict:
        """The ``simulate_from_dict`` spec (without the service's time limit)."""
        return self.model_dump(exclude_none=True, exclude={"time_limit_ms"})


class SimForce(BaseModel):
    s_mm: float
    position_mm: list[float]
    force_mN: list[float]
    normal_mN: float
    tangential_mN: float


class SimulateResponse(BaseModel):
    s_mm: list[float]
    points_mm: list[list[float]]
    tangents: list[list[float]]
    curvature_per_mm: list[float] | list[list[float]]
    forces: list[SimForce]
    converged: bool
    continuation_steps: int
    residual: float
    load_factor: float
    message: str
