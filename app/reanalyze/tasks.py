"""The Dask tasks: one per recording, or per chunk of a long one; what a worker runs
(the route's own code) and how the chunks' frames are joined."""

from __future__ import annotations

import logging
import math
import os
import platform
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from rodforce.app import errors
from rodforce.app.errors import ApiError
from rodforce.app.reanalyze.common import BLAS_ENV, SAFE_SOLVE_ERRORS, _version
from rodforce.app.reanalyze.inputs import Loaded, _problem
from rodforce.app.schemas import EstimateRequest
from rodforce.app.sequence_schemas import SequenceRequest
from rodforce.app.sequences import frame_base, frame_problem, render, run_sequence
from rodforce.app.service import Service
from rodforce.app.settings import Settings
from rodforce.errors import InputError


@dataclass(frozen=True, eq=False)
class Task:
    """What one Dask task solves (sent to a worker; everything in it is picklable).

    ``kind`` "sequence": ``data`` is the whole sequence request; "frame": an estimate
    request; "chunk": the settings with ``data["frames"]`` the frames ``[first, first +
    len)`` of a recording of ``total`` frames, of which ``[lo, hi)`` are returned;
    ``grid`` (M,) mm is the recording's common candidate grid (None: the chunk starts the
    recording and finds it itself).
    """

    recording: str
    kind: str
    data: dict
    settings: Settings
    part: int = 0
    parts: int = 1
    first: int = 0
    lo: int = 0
    hi: int = 0
    total: int = 0
    grid: np.ndarray | None = None

    @property
    def n_out(self) -> int:
        """Frames this task returns."""
        if self.kind == "chunk":
            return self.hi - self.lo
        return len(self.data["frames"]) if self.kind == "sequence" else 1


def plan_chunks(n: int, window: int, chunk_frames: int, context: int
                ) -> list[tuple[int, int, int, int]]:
    """Chunks ``(first, lo, hi, last)`` of a recording of ``n`` frames: frames ``[first,
    last)`` are solved, ``[lo, hi)`` kept. One chunk when ``n <= chunk_frames`` (or
    ``chunk_frames < 1``); else ``ceil(n / chunk_frames)`` chunks of near equal size, each
    with ``max(context, window)`` frames before it and ``window`` after it (a centred
    window of ``window`` frames reaches ``window // 2`` frames either side)."""
    if chunk_frames < 1 or n <= chunk_frames:
        return [(0, 0, n, n)]
    k = math.ceil(n / chunk_frames)
    bounds = [j * n // k for j in range(k + 1)]
    before, after = max(context, window), window
    return [(max(0, a - before), a, b, min(n, b + after))
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def make_tasks(rec: Loaded, settings: Settings, svc: Service, chunk_frames: int,
               context: int) -> list[Task]:
    """The tasks of one loaded recording (several only for a long pooled one)."""
    if rec.kind == "frame":
        return [Task(rec.name, "frame", rec.data, settings)]
    body, data = rec.body, rec.data
    n = len(body.frames)
    plan = plan_chunks(n, body.tracking.window_frames, chunk_frames, context)
    grid = _chunkable(svc, body, plan) if len(plan) > 1 else None
    if grid is None:
        return [Task(rec.name, "sequence", data, settings)]
    shared = {k: v for k, v in data.items() if k != "frames"}
    return [Task(rec.name, "chunk", {**shared, "frames": data["frames"][first:last]},
                 settings, part=j, parts=len(plan), first=first, lo=lo, hi=hi, total=n,
                 grid=None if j == 0 else grid)
            for j, (first, lo, hi, last) in enumerate(plan)]


def _chunkable(svc: Service, body: SequenceRequest, plan: list) -> np.ndarray | None:
    """The recording's common grid when it may be chunked (pooled centred windows, as
    :func:`rodforce.solver.methods.sequence_runs.estimate_sequence` decides from its first
    readable frame; the grid is the first frame's that has one), else None."""
    from rodforce.solver.methods.sequence_runs import pooled
    from rodforce.solver.model.grid import grid_for_problem

    if body.tracking.causal:
        return None
    first = None
    for i, raw in enumerate(body.frames):
        p, _ = frame_problem(svc, body, raw, f"frames[{i}]")
        if isinstance(p, Exception):
            continue
        if first is None:
            first = p
            if not pooled(p):
                return None
        try:
            grid = grid_for_problem(p)
        except SAFE_SOLVE_ERRORS:
            continue
        # the later chunks are given this grid: no frame before its source may be in them
        return grid if plan[1][0] >= i else None
    return None


_SERVICES: dict[Settings, Service] = {}


def _worker_service(settings: Settings) -> Service:
    """The :class:`Service` of this worker process for ``settings`` (built once)."""
    svc = _SERVICES.get(settings)
    if svc is None:
        log = logging.getLogger("rodforce.reanalyze.worker")
        log.setLevel(logging.ERROR)  # a frame that fails is in the errors table
        svc = _SERVICES[settings] = Service(settings, log)
    return svc


def worker_info() -> dict:
    """Run on every worker before the first task: imports the solver, says what runs."""
    import rodforce.solver.methods.estimate  # noqa: F401

    return {"rodforce": _version("rodforce"), "python": platform.python_version(),
            "pid": os.getpid(), **{k: os.environ.get(k, "unset") for k in BLAS_ENV}}


def run_task(task: Task) -> dict:
    """Solve one task on a worker: ``{"frames": [reply entries], "links": ..., "task_s",
    "pid"}``, or ``{"error": [problems], ...}`` when the recording itself is invalid."""
    t0 = time.perf_counter()
    svc = _worker_service(task.settings)
    out: dict[str, Any] = {"frames": [], "links": None}
    try:
        if task.kind == "frame":
            out["frames"] = [_solve_frame(svc, task.data)]
        elif task.kind == "sequence":
            out["frames"] = run_sequence(svc, SequenceRequest.model_validate(task.data))[
                "frames"]
        else:
            out["frames"], out["links"] = _solve_chunk(svc, task)
    except ValidationError as exc:
        out["error"] = [{**e, "error": "invalid_request"}
                        for e in errors.field_errors(exc.errors())]
    except InputError as exc:  # what the sequence route answers with a 422
        out["error"] = [_problem(exc.field, exc.problem, "value_error")]
    out["frames"] = [_compact(f) for f in out["frames"]]
    out.update(task_s=time.perf_counter() - t0, pid=os.getpid())
    return out


def _solve_frame(svc: Service, data: dict) -> dict:
    """One frame as ``POST /v1/estimate`` answers it, as a sequence reply entry."""
    base = {"index": 0, "id": None, "t_s": None}
    try:
        req = EstimateRequest.model_validate(data)
        problem, notes = svc.prepare(req)
    except ValidationError as exc:
        return {**base, "error": errors.invalid(errors.field_errors(exc.errors())).body()}
    except ApiError as exc:
        return {**base, "error": exc.body()}
    except InputError as exc:
        return {**base, "error": errors.from_input_error(exc).body()}
    result = svc.solve_frame(problem, notes)
    if result.error is not None:
        return {**base, "error": result.error.body()}
    return {**result.response, **base}


def _solve_chunk(svc: Service, task: Task) -> tuple[list[dict], dict[int, list]]:
    """Frames ``[lo, hi)`` of a recording, solved from its frames ``[first, last)``.

    :func:`rodforce.solver.methods.sequence_runs.prepare_frames` and
    :func:`~rodforce.solver.methods.sequence_runs.solve_targets` on the chunk, with the
    recording's global frame indices and common grid: every frame is prepared in order
    (each warm-started from the previous), and every target from ``first`` on is solved
    (those before ``lo`` are discarded: they fill the frames' caches of polished fits and
    the windows' shared paths as the whole run would). Track ids are not assigned here:
    ``links[i]`` holds what :func:`rodforce.solver.methods.sequence_runs.assign_tracks` would
    pass to the linker, ``[s_mm, side, magnitude_mN, earlier]``, and the client links
    them in frame order.
    """
    from rodforce.solver.methods.sequence_frames import FrameData
    from rodforce.solver.methods.sequence_runs import (
        CommonGrid,
        link_inputs,
        prepare_frames,
        solve_targets,
    )
    from rodforce.solver.problem import Result

    body = SequenceRequest.model_validate(task.data)
    tracking = body.tracking.to_solver()
    tracking.validate()
    W, half = tracking.window_frames, tracking.window_frames // 2
    first, last = task.first, task.first + len(body.frames)
    bases, notes, problems = {}, {}, {}
    grid_for = CommonGrid() if task.grid is None else (lambda _p, g=task.grid: g)
    for j, raw in enumerate(body.frames):
        i = first + j
        bases[i] = frame_base(i, raw)
        problems[i], notes[i] = frame_problem(svc, body, raw, f"frames[{i}]")
    prepared = prepare_frames(problems, grid_for)
    good = [i for i, fd in prepared.items() if isinstance(fd, FrameData)]
    where = {i: k for k, i in enumerate(good)}
    solved = solve_targets(prepared, tracking, range(first, task.hi))
    frames, links = [], {}
    for i in range(task.lo, task.hi):
        res, early = solved[i]
        if isinstance(res, Result):
            links[i] = [*link_inputs(res), early]
            pos = where[i]
            if (pos - half < 0 < first) or (pos - half > len(good) - W and last < task.total):
                res.warnings.append("reanalyze: this frame's window was cut at a chunk edge "
                                    "(bad frames in the chunk's context); rerun with a "
                                    "larger --chunk-context")
        frames.append(render(svc, bases[i], res, notes[i], f"frames[{i}]", None))
    return frames, links


def _compact(frame: dict) -> dict:
    """A reply entry without what the tables do not keep (fitted shape, certificate)."""
    out = dict(frame)
    if isinstance(out.get("fit"), dict):
        out["fit"] = {k: v for k, v in out["fit"].items() if k not in ("shape_mm",
                                                                       "shape_s_mm")}
    if isinstance(out.get("solver"), dict):
        out["solver"] = {k: v for k, v in out["solver"].items() if k != "certificate"}
    return out


def join_parts(parts: list[dict], drift_mm: float | None) -> list[dict]:
    """The frames of a recording from its tasks' results (in part order). Chunks
    (``drift_mm``: the tracking's ``max_drift_mm_per_frame``) get their track ids here,
    linked once in frame order as the whole run links them; None: one whole task."""
    frames = [f for p in parts for f in p["frames"]]
    if drift_mm is None:
        return frames
    from rodforce.solver.methods.tracks import TrackLinker

    linker = TrackLinker(drift_mm)
    links = {i: v for p in parts for i, v in (p["links"] or {}).items()}
    for fr in frames:
        link = links.get(fr["index"])
        if link is None:
            continue
        s, side, mag, early = link
        ids = linker.link(fr["index"], np.array(s, dtype=float), np.array(side, dtype=float),
                          np.array(mag, dtype=float), early)
        for force, tid in zip(fr["forces"], ids, strict=True):
            force["track_id"] = int(tid)
    return frames
