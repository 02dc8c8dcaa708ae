"""Sequences on the service: turning frames into solver problems and results into replies.

Shared by ``POST /v1/estimate/sequence``, ``/v1/stream`` and ``rodforce track``: a frame
is validated and prepared like a single ``/v1/estimate`` request (its errors named
``frames[i].…``), the solver's sequence method
(:mod:`rodforce.solver.methods.sequence_runs`) solves them, and each result is rendered as a
``/v1/estimate`` reply with ``index``, ``id`` and ``t_s``.
"""

from __future__ import annotations

import time

from rodforce.app import errors
from rodforce.app.errors import ApiError
from rodforce.app.render import estimate_response
from rodforce.app.sequence_schemas import SequenceFrame, SequenceRequest, SequenceSettings
from rodforce.solver.methods.sequence_runs import SequenceSession, estimate_sequence
from rodforce.solver.methods.tracks import TrackLinker


class FrameFailed(Exception):
    """A frame that could not be turned into a problem: its :class:`ApiError`."""

    def __init__(self, error: ApiError) -> None:
        super().__init__(error.message)
        self.error = error


def frame_base(index: int, raw) -> dict:
    """``index``, and ``id`` / ``t_s`` echoed even when the frame is invalid."""
    base: dict = {"index": index, "id": None, "t_s": None}
    if isinstance(raw, dict):
        if type(raw.get("id")) in (str, int):
            base["id"] = raw["id"]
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


def render(svc, base: dict, result, warnings: list[str], prefix: str,
           request_id: str | None) -> dict:
    """A frame's reply entry from its result (or its exception)."""
    if isinstance(result, FrameFailed):
        svc.metrics.frames.labels("sequence", "invalid").inc()
        return {**base, "error": result.error.body(request_id)}
    if isinstance(result, Exception):
        err = svc.error_of(result, prefix)
        kind = "failed" if err.status >= 500 else "invalid"
        svc.metrics.frames.labels("sequence", kind).inc()
        return {**base, "error": err.body(request_id)}
    body = estimate_response(result)
    body["warnings"] = list(body.get("warnings", [])) + warnings
    svc.metrics.frames.labels("sequence", "ok").inc()
    return {**body, **base}


def tracks_out(linker: TrackLinker, bases: list[dict]) -> list[dict]:
    """The ``tracks`` of a reply, with frame ids from ``bases`` (one per frame)."""
    def name(i: int):
        return bases[i]["id"] if bases[i]["id"] is not None else i

    out = []
    for t in linker.tracks:
        out.append({
            "track_id": t.track_id, "first_frame": name(t.frames[0]),
            "last_frame": name(t.frames[-1]), "first_index": t.frames[0],
            "last_index": t.frames[-1], "frames_seen": len(t.frames),
            "s_mm_first": t.s_mm[0], "s_mm_last": t.s_mm[-1],
            "mean_magnitude_mN": sum(t.magnitude_mN) / len(t.magnitude_mN),
            "max_magnitude_mN": max(t.magnitude_mN)})
    return out


def run_sequence(svc, body: SequenceRequest, request_id: str | None = None) -> dict:
    """The ``/v1/estimate/sequence`` reply (on a worker thread)."""
    t0 = time.perf_counter()
    bases, problems, notes = [], [], []
    for i, raw in enumerate(body.frames):
        bases.append(frame_base(i, raw))
        p, w = frame_problem(svc, body, raw, f"frames[{i}]")
        problems.append(p)
        notes.append(w)
    results, linker = estimate_sequence(problems, body.tracking.to_solver(), svc.estimate_fn)
    frames = [render(svc, bases[i], r, notes[i], f"frames[{i}]", request_id)
              for i, r in enumerate(results)]
    ok = sum(1 for f in frames if "error" not in f)
    return {"frames": frames, "tracks": tracks_out(linker, bases), "succeeded": ok,
            "failed": len(frames) - ok, "time_ms": (time.perf_counter() - t0) * 1e3}


class StreamRun:
    """One live stream: the settings, the causal session and the frames' ids."""

    def __init__(self, svc, settings: SequenceSettings) -> None:
        self.svc = svc
        self.settings = settings
        self.session = SequenceSession(settings.tracking.to_solver(), svc.estimate_fn)
        self.bases: list[dict] = []

    def push(self, index: int, raw) -> dict:
        """Solve the frame received as number ``index`` (frames skipped by a stream that
        fell behind leave gaps, which the drift bound scales with); its reply entry."""
        base = frame_base(index, raw)
        while len(self.bases) < index:
            self.bases.append({"index": len(self.bases), "id": None, "t_s": None})
        self.bases.append(base)
        i = index
        prefix = "frame"
        p, w = frame_problem(self.svc, self.settings, raw, prefix)
        return render(self.svc, base, self.session.push(i, p), w, prefix, None)

    def tracks(self) -> list[dict]:
        return tracks_out(self.session.linker, self.bases)
