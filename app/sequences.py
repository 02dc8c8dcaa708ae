"""Sequences on the service: turning frames into solver problems and results into replies.

Shared by ``POST /v1/estimate/sequence``, ``/v1/stream`` and ``rodforce track``: a frame
is validated and prepared like a single ``/v1/estimate`` request (its errors named
``frames[i].…``), the solver's sequence runner
(:class:`rodforce.solver.methods.sequence_runner.SequenceRunner`) solves them, and each
outcome is rendered as a ``/v1/estimate`` reply with ``index``, ``id`` and ``t_s``.
"""

from __future__ import annotations

import time

from rodforce.app import errors
from rodforce.app.errors import ApiError
from rodforce.app.render import estimate_response
from rodforce.app.sequence_schemas import SequenceFrame, SequenceRequest, SequenceSettings
from rodforce.errors import InputError
from rodforce.solver.methods.noise_recording import with_recording_noise
from rodforce.solver.methods.sequence_runner import FrameOutcome, SequenceRunner
from rodforce.solver.methods.tracks import TrackLinker
from rodforce.tracking import MAX_ID_CHARS


class FrameFailed(Exception):
    """A frame that could not be turned into a problem: its :class:`ApiError`."""

    def __init__(self, error: ApiError) -> None:
        super().__init__(error.message)
        self.error = error


def frame_base(index: int, raw) -> dict:
    """``index``, and ``id`` / ``t_s`` echoed even when the frame is invalid."""
    base: dict = {"index": index, "id": None, "t_s": None}
    if isinstance(raw, dict):
        fid = raw.get("id")
        if type(fid) is int or (type(fid) is str and len(fid) <= MAX_ID_CHARS):
            base["id"] = fid
        if type(raw.get("t_s")) in (int, float):
            base["t_s"] = float(raw["t_s"])
    return base


def frame_problem(svc, settings: SequenceSettings, raw, prefix: str):
    """``(problem, input warnings)`` of one raw frame, or ``(FrameFailed, [])``."""
    try:
        frame = SequenceFrame.model_validate(raw)
        return svc.prepare(settings.frame_request(frame), prefix)
    except (*errors.FRAME_INPUT_ERRORS, ApiError) as exc:
        return FrameFailed(errors.frame_error(exc, prefix)), []


def render(svc, base: dict, outcome: FrameOutcome, warnings: list[str], prefix: str,
           request_id: str | None) -> dict:
    """A frame's reply entry from its outcome."""
    result = outcome.result if outcome.error is None else outcome.error
    if isinstance(result, FrameFailed):
        svc.count_frame("sequence", "invalid")
        return {**base, "error": result.error.body(request_id)}
    if isinstance(result, Exception):
        err = svc.error_of(result, prefix)
        kind = "failed" if err.status >= 500 else "invalid"
        svc.count_frame("sequence", kind)
        return {**base, "error": err.body(request_id)}
    body = estimate_response(result)
    body["warnings"] = list(body.get("warnings", [])) + warnings
    svc.count_frame("sequence", "ok")
    return {**body, **base}


def tracks_out(linker: TrackLinker, name) -> list[dict]:
    """The ``tracks`` of a reply; ``name(index)`` is a frame's id (or its index)."""
    return [{"track_id": t.track_id, "first_frame": name(t.first_frame),
             "last_frame": name(t.last_frame), "first_index": t.first_frame,
             "last_index": t.last_frame, "frames_seen": t.frames_seen,
             "s_mm_first": t.s_mm_first, "s_mm_last": t.s_mm_last,
             "mean_magnitude_mN": t.mean_magnitude_mN,
             "max_magnitude_mN": t.max_magnitude_mN} for t in linker.tracks]


def _name_of(base: dict):
    return base["id"] if base["id"] is not None else base["index"]


def run_sequence(svc, body: SequenceRequest, request_id: str | None = None) -> dict:
    """The ``/v1/estimate/sequence`` reply (on a worker: a thread, or a worker process's
    service, :mod:`rodforce.app.worker`)."""
    t0 = time.perf_counter()
    bases, problems, notes = [], [], []
    for i, raw in enumerate(body.frames):
        bases.append(frame_base(i, raw))
        p, w = frame_problem(svc, body, raw, f"frames[{i}]")
        problems.append(p)
        notes.append(w)
    try:
        problems = with_recording_noise(problems)
        runner = SequenceRunner(body.tracking.to_solver(), svc.estimate_fn)
        outcomes = runner.solve(problems)
    except InputError as exc:  # settings no frame can be solved with: the request's 422
        raise errors.from_input_error(exc) from None
    frames = [render(svc, bases[o.index], o, notes[o.index], f"frames[{o.index}]",
                     request_id) for o in outcomes]
    ok = sum(1 for f in frames if "error" not in f)
    return {"frames": frames, "tracks": tracks_out(runner.linker, lambda i: _name_of(bases[i])),
            "succeeded": ok, "failed": len(frames) - ok,
            "time_ms": (time.perf_counter() - t0) * 1e3}


class StreamRun:
    """One live stream: the settings, the causal runner and the names of the frames
    that begin or end a track (nothing else is kept per frame)."""

    def __init__(self, svc, settings: SequenceSettings) -> None:
        self.svc = svc
        self.settings = settings
        self.runner = SequenceRunner(settings.tracking.to_solver(), svc.estimate_fn)
        self._names: dict[int, str | int] = {}

    def push(self, index: int, raw) -> dict:
        """Solve the frame received as number ``index`` (frames skipped by a stream that
        fell behind leave gaps, which the drift bound scales with); its reply entry."""
        base = frame_base(index, raw)
        prefix = "frame"
        p, w = frame_problem(self.svc, self.settings, raw, prefix)
        out = self.runner.push(p, index)
        if out.result is not None and out.result.forces:
            self._names[index] = _name_of(base)
            self._forget()
        return render(self.svc, base, out, w, prefix, None)

    def _forget(self) -> None:
        """Keep the names of the frames a track begins or (so far) ends in."""
        if len(self._names) > 4 * len(self.runner.linker.tracks) + 64:
            used = {f for t in self.runner.linker.tracks for f in (t.first_frame,
                                                                  t.last_frame)}
            self._names = {i: v for i, v in self._names.items() if i in used}

    def tracks(self) -> list[dict]:
        return tracks_out(self.runner.linker, lambda i: self._names.get(i, i))
