"""Sequences in the library: :func:`track` for a recording, :class:`Tracker` for a live
source.

Both run the solver's :class:`~rodforce.solver.methods.sequence_runner.SequenceRunner`,
which also serves ``POST /v1/estimate/sequence`` (what :func:`track` gives) and
``/v1/stream`` (what :meth:`Tracker.push` gives). The settings are
:func:`rodforce.estimate`'s keyword arguments plus ``tracking={"window_frames": 8,
"causal": False, "max_drift_mm_per_frame": 2.0, "pool_magnitudes": True}`` as in the
request.

With known positions, a sequence's point order is checked once rather than on every
frame: the other order is fitted on the first frame and again only for a frame that
fits worse than the recent ones (one that comes the wrong way round does), see
:class:`~rodforce.solver.methods.input_checks.OrderMemory`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rodforce.api import make_problem
from rodforce.errors import InputError
from rodforce.solver.methods.noise_recording import with_recording_noise
from rodforce.solver.methods.sequence import Tracking
from rodforce.solver.methods.sequence_runner import FrameOutcome, SequenceRunner
from rodforce.solver.methods.tracks import Track
from rodforce.solver.problem import Problem, Result

__all__ = ["MAX_ID_CHARS", "Recording", "Tracker", "track"]

MAX_ID_CHARS = 128
"""The longest frame id (characters): an id is echoed in replies and in the tracks, and
the cap bounds what a client can make the service hold and send back."""
_FRAME_KEYS = ("id", "t_s", "points_mm")


def _tracking(value: Mapping | Tracking | None, causal: bool | None = None) -> Tracking:
    if isinstance(value, Tracking):
        t = value
    elif value is None:
        t = Tracking()
    elif isinstance(value, Mapping):
        known = [f.name for f in dataclasses.fields(Tracking)]
        unknown = sorted(set(value) - set(known))
        if unknown:
            raise InputError(f"tracking.{unknown[0]}",
                             f"unknown setting (one of {', '.join(known)})")
        t = Tracking(**value)
    else:
        raise InputError("tracking", f"must be a dict of settings, got {type(value).__name__}")
    if causal is not None:
        if isinstance(value, Mapping) and value.get("causal") is False:
            raise InputError("tracking.causal", "a Tracker answers each frame from it and "
                             "the earlier frames only (causal); use rodforce.track for a "
                             "centred window over a recording")
        t = dataclasses.replace(t, causal=causal)
    t.validate()
    return t


def _check_settings(bending_stiffness_Nmm2, settings: dict) -> None:
    """Raise the ``InputError`` that any frame would raise for these settings."""
    anchor = settings.get("anchor")
    pos = anchor.get("position_mm") if isinstance(anchor, Mapping) else None
    rest = settings.get("rest_points_mm")
    d = 2
    if pos is not None and np.ndim(pos) == 1 and len(pos) in (2, 3):
        d = len(pos)
    elif rest is not None and np.ndim(rest) == 2 and np.shape(rest)[1] in (2, 3):
        d = np.shape(rest)[1]
    length = settings.get("instrument_length_mm") or 200.0
    s = np.linspace(0.0, float(length), 401)
    straight = np.zeros((len(s), d))
    straight[:, 0] = s
    problem = make_problem(straight, bending_stiffness_Nmm2, **settings)
    try:
        problem.validate()
    except InputError as exc:
        if not exc.field.startswith("centerline"):
            raise


def _frame(frame: Any, where: str) -> tuple[Any, float | None, str | int | None]:
    """``(points, t_s, id)`` of one frame given as an array or a dict."""
    if not isinstance(frame, Mapping):
        return frame, None, None
    unknown = sorted(set(frame) - set(_FRAME_KEYS))
    if unknown:
        raise InputError(f"{where}.{unknown[0]}",
                         f"unknown key (one of {', '.join(_FRAME_KEYS)})")
    if "points_mm" not in frame:
        raise InputError(f"{where}.points_mm", "required: the (n, d) centerline in mm")
    fid, t_s = frame.get("id"), frame.get("t_s")
    return frame["points_mm"], _time(t_s, f"{where}.t_s"), _id(fid, f"{where}.id")


def _id(fid, where: str) -> str | int | None:
    if fid is None or type(fid) is int:
        return fid
    if type(fid) is not str:
        raise InputError(where, f"must be a string or an integer, got {type(fid).__name__}")
    if len(fid) > MAX_ID_CHARS:
        raise InputError(where, f"at most {MAX_ID_CHARS} characters, got {len(fid)}")
    return fid


def _time(t_s, where: str) -> float | None:
    if t_s is None:
        return None
    if isinstance(t_s, bool) or not isinstance(t_s, int | float) or not math.isfinite(t_s):
        raise InputError(where, f"must be a finite number of seconds, got {t_s!r}")
    return float(t_s)


def _error_entry(exc: Exception, prefix: str) -> dict:
    """A frame's error as the service words it: bad input names the field."""
    if isinstance(exc, InputError):
        field_ = f"{prefix}.{exc.field}" if prefix else exc.field
        return {"error": "invalid_request", "message": f"{field_}: {exc.problem}",
                "errors": [{"field": field_, "message": exc.problem, "type": "value_error"}]}
    field_ = f"{prefix}.solver" if prefix else "solver"
    message = f"this frame could not be solved: {exc or type(exc).__name__}"
    return {"error": "solve_failed", "message": f"{field_}: {message}",
            "errors": [{"field": field_, "message": message, "type": "solve_failed"}]}


def _failed(problem: Problem | Exception, error: dict) -> Result:
    method = problem.method if isinstance(problem, Problem) else "auto"
    return Result(forces=[], rms_residual_mm=math.nan, max_residual_mm=math.nan,
                  method=str(method), backend="", status="failed", time_ms=0.0, error=error)


@dataclass
class Recording:
    """What :func:`track` returns.

    Attributes
    ----------
    frames : list of Result
        One per frame, in order; each force has its ``track_id``; a frame that could not
        be solved has ``.error`` (the service's error entry) and no forces.
    tracks : list of Track
        Each contact over the frames it was seen in (``first_frame``, ``last_frame``:
        frame positions; ``frames_seen``, ``s_mm_first``, ``s_mm_last``,
        ``mean_magnitude_mN``, ``max_magnitude_mN``).
    ids : list
        Each frame's id (None where none was given).
    """

    frames: list[Result]
    tracks: list[Track]
    ids: list[str | int | None] = field(default_factory=list)


def track(frames: Sequence[Any], bending_stiffness_Nmm2: float | Sequence[Sequence[float]], *,
          tracking: Mapping | None = None, known_positions_mm: Sequence[float] | None = None,
          rest_points_mm: np.ndarray | None = None, **settings: Any) -> Recording:
    """Contact forces of a recorded sequence, tracked and pooled across frames.

    Parameters
    ----------
    frames : sequence of array_like (n, d) or of dict
        The centerlines in time order (mm, tip first unless ``order`` says otherwise),
        or dicts ``{"id"?, "t_s"?, "points_mm"}``.
    bending_stiffness_Nmm2 : float or array_like (m, 2)
        EI in N·mm² (or ``[s_mm, EI]`` rows), as in :func:`rodforce.estimate`.
    tracking : dict, optional
        ``window_frames`` (8), ``causal`` (False), ``max_drift_mm_per_frame`` (2.0),
        ``pool_magnitudes`` (True).
    known_positions_mm, rest_points_mm, **settings
        As :func:`rodforce.estimate` takes them (``contacts``, ``friction``, ``anchor``,
        ``method``, ``time_limit_ms`` (per frame), ...).

    Returns
    -------
    Recording
        ``.frames`` (one :class:`~rodforce.solver.problem.Result` per frame) and
        ``.tracks``; what ``POST /v1/estimate/sequence`` answers.

    Raises
    ------
    rodforce.errors.InputError
        Bad settings (``.field`` names the setting), before any frame is solved.
    """
    t = _tracking(tracking)
    shared = dict(settings, known_positions_mm=known_positions_mm,
                  rest_points_mm=rest_points_mm)
    _check_settings(bending_stiffness_Nmm2, shared)
    if isinstance(frames, np.ndarray) and frames.ndim == 2:
        raise InputError("frames", "must be a list of centerlines, got one (n, d) array")
    problems: list[Problem | Exception] = []
    ids: list[str | int | None] = []
    for i, fr in enumerate(frames):
        try:
            points, _, fid = _frame(fr, f"frames[{i}]")
            ids.append(fid)
            problems.append(make_problem(points, bending_stiffness_Nmm2, **shared))
        except InputError as exc:
            ids.append(None)
            problems.append(exc)
    if not problems:
        raise InputError("frames", "at least one frame is needed")
    problems = with_recording_noise(problems)
    runner = SequenceRunner(t)
    results = [_result(o, problems[o.index], f"frames[{o.index}]")
               for o in runner.solve(problems)]
    return Recording(results, runner.tracks, ids)


def _result(out: FrameOutcome, problem, prefix: str) -> Result:
    if out.error is None:
        return out.result
    if isinstance(out.error, InputError) and out.error.field.startswith("frames["):
        prefix = ""  # already named
    return _failed(problem, _error_entry(out.error, prefix))


class Tracker:
    """A live source, frame by frame: each frame answered from it and the earlier
    frames of its window (``causal``), what ``/v1/stream`` answers.

    Parameters
    ----------
    bending_stiffness_Nmm2, tracking, known_positions_mm, rest_points_mm, **settings
        As :func:`track` (``tracking.causal`` is implied).

    Raises
    ------
    rodforce.errors.InputError
        Bad settings, at once.

    Examples
    --------
    >>> import rodforce
    >>> tracker = rodforce.Tracker(600.0, tracking={"window_frames": 4})  # doctest: +SKIP
    >>> result = tracker.push(points_mm, t_s=0.0)                        # doctest: +SKIP
    """

    def __init__(self, bending_stiffness_Nmm2: float | Sequence[Sequence[float]], *,
                 tracking: Mapping | None = None,
                 known_positions_mm: Sequence[float] | None = None,
                 rest_points_mm: np.ndarray | None = None, **settings: Any) -> None:
        self._tracking = _tracking(tracking, causal=True)
        self._ei = bending_stiffness_Nmm2
        self._shared = dict(settings, known_positions_mm=known_positions_mm,
                            rest_points_mm=rest_points_mm)
        _check_settings(bending_stiffness_Nmm2, self._shared)
        self._runner = SequenceRunner(self._tracking)

    @property
    def tracks(self) -> list[Track]:
        """The tracks so far."""
        return self._runner.tracks

    def push(self, points_mm: Any, t_s: float | None = None, id: str | int | None = None
             ) -> Result:
        """The answer of the next frame (mm, (n, d)); forces carry their ``track_id``.

        Raises
        ------
        rodforce.errors.InputError
            A bad frame (the tracker goes on with the next one).
        """
        _time(t_s, "t_s")
        _id(id, "id")
        problem = make_problem(points_mm, self._ei, **self._shared)
        out = self._runner.push(problem)
        if isinstance(out.error, InputError):
            raise out.error
        return _result(out, problem, "")
