"""Schemas of a sequence of frames: ``POST /v1/estimate/sequence`` and ``/v1/stream``."""

from __future__ import annotations

from pydantic import BaseModel, Field, SkipValidation, StrictBool, field_validator

from rodforce.app.schemas import (
    Centerline,
    Count,
    ErrorResponse,
    EstimateRequest,
    EstimateResponse,
    Finite,
    FrameSettings,
    Strict,
)
from rodforce.solver.methods.sequence import MAX_WINDOW_FRAMES
from rodforce.solver.methods.sequence import Tracking as SolverTracking
from rodforce.tracking import MAX_ID_CHARS


class Tracking(Strict):
    """How the frames share evidence."""

    window_frames: Count = Field(8, ge=1, le=MAX_WINDOW_FRAMES,
                                 description="Frames pooled for each frame (1: each alone)")
    causal: StrictBool = Field(False, description="Use only the current and earlier frames (what "
                         "/v1/stream gives); false: a window centred on each frame")
    max_drift_mm_per_frame: Finite = Field(
        2.0, ge=0, le=50, description="How far a contact may move along the wire between "
        "consecutive frames (mm)")
    pool_magnitudes: StrictBool = Field(
        True, description="Pool each contact's magnitude along the frames it is present in "
        "(a straight line in time, as its position); false: each frame's own fit")

    def to_solver(self) -> SolverTracking:
        return SolverTracking(self.window_frames, self.causal, self.max_drift_mm_per_frame,
                              self.pool_magnitudes)


class SequenceFrame(Strict):
    """One frame of a sequence."""

    id: str | int | None = Field(None, description=f"Client's frame id (at most "
                                 f"{MAX_ID_CHARS} characters), echoed in the reply")
    t_s: Finite | None = Field(None, description="Acquisition time (s)")
    centerline: Centerline

    @field_validator("id")
    @classmethod
    def _short_id(cls, v: str | int | None) -> str | int | None:
        if isinstance(v, str) and len(v) > MAX_ID_CHARS:
            raise ValueError(f"at most {MAX_ID_CHARS} characters, got {len(v)}")
        return v


class SequenceSettings(FrameSettings):
    """The part of a sequence request shared by every frame (also the first message of
    ``/v1/stream``, as ``{"settings": ...}``)."""

    tracking: Tracking = Field(default_factory=Tracking)

    def frame_request(self, frame: SequenceFrame) -> EstimateRequest:
        return EstimateRequest(
            centerline=frame.centerline, instrument=self.instrument, anchor=self.anchor,
            contacts=self.contacts, friction=self.friction, smoothing=self.smoothing,
            method=self.method, solver=self.solver, time_limit_ms=self.time_limit_ms)


class SequenceRequest(SequenceSettings):
    """Frames of one instrument in time order, solved together.

    Frames are validated one by one, so a bad frame gets its own error entry and the
    others are still solved (and pooled without it).
    """

    frames: list[SkipValidation[SequenceFrame]] = Field(..., min_length=1)


class SequenceFrameOut(EstimateResponse):
    """A frame's reply: as ``/v1/estimate``'s, each force with its ``track_id``."""

    index: int
    id: str | int | None = None
    t_s: float | None = None


class SequenceFrameError(BaseModel):
    index: int
    id: str | int | None = None
    t_s: float | None = None
    error: ErrorResponse


class TrackOut(BaseModel):
    """One contact over the frames it was seen in."""

    track_id: int
    first_frame: str | int | None = Field(..., description="id (or index) of its first frame")
    last_frame: str | int | None = Field(..., description="id (or index) of its last frame")
    first_index: int
    last_index: int
    frames_seen: int
    s_mm_first: float
    s_mm_last: float
    mean_magnitude_mN: float
    max_magnitude_mN: float


class SequenceResponse(BaseModel):
    frames: list[SequenceFrameOut | SequenceFrameError] = Field(
        ..., description="One entry per frame, in request order")
    tracks: list[TrackOut]
    succeeded: int
    failed: int
    time_ms: float
