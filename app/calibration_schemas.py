"""The calibration's request and reply (``POST /v1/calibrate``, ``rodforce calibrate``).

No web framework here: the CLI uses it as it is. Frames are validated one by one, so that
every error names its frame (``frames[2].loads[0].s_mm``); :func:`calibration_problem`
turns a request into the solver's :class:`~rodforce.solver.calibrate.CalibrationProblem`
and :func:`solve` into the reply, raising :class:`CalibrationRefused` with the field
errors of a bad request.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, Field, SkipValidation, ValidationError

from rodforce.app.messages import field_errors
from rodforce.app.schemas import Anchor, Centerline, Finite, Smoothing, Strict
from rodforce.errors import InputError
from rodforce.solver import problem as sp
from rodforce.solver.calibrate import (
    CalibrationFrame,
    CalibrationProblem,
    Load,
    ProfileSpec,
    calibrate,
)
from rodforce.solver.calibrate.inputs import MAX_GRID_NODES, MAX_LOADS_PER_FRAME


class CalibrationRefused(Exception):
    """A request that cannot be calibrated: ``errors`` are ``{"field", "message",
    "type"}`` entries, each naming its frame and field."""

    def __init__(self, errors: list[dict]):
        super().__init__("; ".join(f"{e['field']}: {e['message']}" for e in errors[:3]))
        self.errors = errors


class LoadIn(Strict):
    """A known load: where it acts and the force the surroundings exert on the wire."""

    s_mm: Finite = Field(..., description="Arclength from the distal tip where it acts (mm)")
    force_mN: list[Finite] = Field(
        ..., min_length=2, max_length=3,
        description="Force on the wire (mN) in the frame of the points: a load cell's "
        "reading as its vector, a hanging mass m (g) as m·9.81 mN along gravity")


class CalibrationFrameIn(Strict):
    """One frame: the centerline (as in /v1/estimate) and its known loads."""

    id: str | int | None = Field(None, description="Client's frame id, echoed in the fit")
    centerline: Centerline
    loads: list[LoadIn] = Field(..., max_length=MAX_LOADS_PER_FRAME,
                                description="The loads bending the wire in this frame")


class ProfileIn(Strict):
    """The shape of EI(s) to find."""

    kind: Literal["constant", "soft_tip", "table"] = Field(
        "constant", description="constant; soft_tip (tip length, tip EI, body EI); table "
        "(piecewise linear on grid_mm, with a smoothness penalty)")
    grid_mm: list[Finite] | None = Field(
        None, max_length=MAX_GRID_NODES, description="table: nodes (mm from the tip, "
        "increasing); default every 10 mm")
    transition_mm: Finite = Field(0.0, ge=0, le=100, description="soft_tip: length over which "
                                  "the stiffness changes (0: a sharp step)")
    tip_length_range_mm: list[Finite] | None = Field(
        None, min_length=2, max_length=2, description="soft_tip: [lo, hi] searched (mm); "
        "default 1 mm to 10 mm short of the shortest frame")
    smoothness: Finite | None = Field(None, ge=0, description="table: penalty weight; null "
                                      "chooses it from the data")


class CalibrateRequest(Strict):
    """Body of ``POST /v1/calibrate``: frames of one wire with known loads."""

    frames: list[SkipValidation[CalibrationFrameIn]] = Field(..., min_length=1)
    anchor: Anchor = Field(default_factory=Anchor,
                           description="How the proximal end is held (as in /v1/estimate)")
    profile: ProfileIn = Field(default_factory=ProfileIn)
    smoothing: Smoothing = Field(default_factory=Smoothing)


class ProfileOut(BaseModel):
    kind: str
    bending_stiffness_Nmm2: list[list[float]] = Field(
        ..., description="[[s_mm, EI_Nmm2], ...]: what instrument.bending_stiffness_Nmm2 "
        "takes (a sharp step as two rows 1e-3 mm apart)")
    ci95_Nmm2: list[list[float | None]] = Field(
        ..., description="[[s_mm, lo, hi], ...]: 95 % interval of EI per row; null where the "
        "frames cannot bound it (hi: a rigid segment is not excluded; both: no load reaches)")
    tip_length_mm: float | None = None
    tip_Nmm2: float | None = None
    body_Nmm2: float | None = None
    tip_length_ci95_mm: list[float | None] | None = None
    tip_ci95_Nmm2: list[float | None] | None = None
    body_ci95_Nmm2: list[float | None] | None = None
    transition_mm: float | None = None
    smoothness: float | None = None


class LoadFitOut(BaseModel):
    s_mm: float
    position_mm: list[float] = Field(..., description="Where it acts on the fitted shape (mm)")


class FrameFitOut(BaseModel):
    index: int
    id: str | int | None = None
    point_order: str
    point_order_source: str
    rms_residual_mm: float
    max_residual_mm: float
    noise_sigma_mm: float = Field(..., description="Residual per coordinate (mm): the "
                                  "frame counts with weight 1/σ²")
    point_noise_mm: float
    loads: list[LoadFitOut]
    shape_mm: list[list[float]] = Field(..., description="The fitted shape, up to 101 points")
    shape_s_mm: list[float]


class CalibrationFitOut(BaseModel):
    frames: list[FrameFitOut]
    rms_residual_mm: float
    noise_sigma_mm: float
    variance_factor: float = Field(..., description="Weighted residual variance per degree "
                                   "of freedom (Birge ratio)")
    correlation_factor: float = Field(..., description="Largest widening of a variance for "
                                      "correlated residuals (1: white)")
    iterations: int
    converged: bool


class CalibrateResponse(BaseModel):
    profile: ProfileOut
    fit: CalibrationFitOut
    warnings: list[str]
    time_ms: float


def _frame(raw, i: int, max_nodes: int | None) -> CalibrationFrame:
    prefix = f"frames[{i}]"
    try:
        fr = CalibrationFrameIn.model_validate(raw)
    except ValidationError as exc:
        raise CalibrationRefused(field_errors(exc.errors(), prefix)) from None
    except InputError as exc:
        raise CalibrationRefused([{"field": f"{prefix}.{exc.field}", "message": exc.problem,
                                   "type": "value_error"}]) from None
    n = fr.centerline.n_points
    if max_nodes is not None and n > max_nodes:
        raise CalibrationRefused([{
            "field": f"{prefix}.centerline.points", "type": "limit_exceeded",
            "message": f"{n} points exceed the server limit of {max_nodes} "
                       "(RODFORCE_MAX_NODES); resample the centerline more coarsely"}])
    loads = tuple(Load(ld.s_mm, np.asarray(ld.force_mN, dtype=float)) for ld in fr.loads)
    return CalibrationFrame(fr.centerline.points_mm(), loads, fr.centerline.order, fr.id)


def calibration_problem(body: CalibrateRequest, max_nodes: int | None = None
                        ) -> CalibrationProblem:
    """The solver's problem of a request; :class:`CalibrationRefused` listing every bad
    frame's errors."""
    frames, errors = [], []
    for i, raw in enumerate(body.frames):
        try:
            frames.append(_frame(raw, i, max_nodes))
        except CalibrationRefused as exc:
            errors += exc.errors
    if errors:
        raise CalibrationRefused(errors)
    a, p, s = body.anchor, body.profile, body.smoothing
    return CalibrationProblem(
        frames=tuple(frames),
        profile=ProfileSpec(p.kind, None if p.grid_mm is None else tuple(p.grid_mm),
                            p.transition_mm,
                            None if p.tip_length_range_mm is None
                            else tuple(p.tip_length_range_mm), p.smoothness),
        anchor=sp.Anchor(a.mode, a.at,
                         None if a.position_mm is None else np.asarray(a.position_mm, float),
                         None if a.tangent is None else np.asarray(a.tangent, float)),
        smoothing=sp.Smoothing(s.method, s.window_mm, s.polyorder))


def solve(body: CalibrateRequest, max_nodes: int | None = None) -> dict:
    """The reply to a calibration request (``CalibrateResponse``); bad input raises
    :class:`CalibrationRefused`."""
    problem = calibration_problem(body, max_nodes)
    try:
        result = calibrate(problem)
    except InputError as exc:
        raise CalibrationRefused([{"field": exc.field, "message": exc.problem,
                                   "type": "value_error"}]) from None
    reply = CalibrateResponse.model_validate(result.to_dict())
    return reply.model_dump(mode="json", exclude_unset=True)
