"""The Dask tasks: one per recording, or per chunk of a long one; what a worker runs
(the route's own code) and how the chunks' frames are joined."""

from __future__ import annotations

import logging
import os
import platform
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from rodforce.app import errors
from rodforce.app.errors import ApiError
from rodforce.app.reanalyze.common import BLAS_ENV, package_version
from rodforce.app.reanalyze.inputs import Loaded, problem_entry
from rodforce.app.schemas import EstimateRequest
from rodforce.app.sequence_schemas import SequenceRequest
from rodforce.app.sequences import frame_base, frame_problem, render, run_sequence
from rodforce.app.service import Service
from rodforce.app.settings import Settings
from rodforce.errors import InputError
from rodforce.solver.methods.sequence_runner import (
    FrameOutcome,
    LinkInput,
    SequenceRunner,
    plan_chunks,
)


@dataclass(frozen=True, eq=False)
class Task:
    """What one Dask task solves (sent to a worker; everything in it is picklable).

    ``kind`` "sequence": ``data`` is the whole sequence request; "frame": an estimate
    request; "chunk": the settings with ``data["frames"]`` the frames ``[first, first +
    len)`` of a recording of ``total`` frames, of which ``[lo, hi)`` are returned;
    ``grid`` (M,) mm is the recording's common candidate grid. ``settings`` are only the
    limits a solve needs (:func:`solve_settings`): no API key, origins or pool sizes.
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


def solve_settings(settings: Settings) -> Settings:
    """The part of the service's settings that a worker's solve needs (the limits on a
    frame); the rest (API key, origins, pool and stream settings) stays at its default
    and is not sent to the workers."""
    keep = ("max_body_mb", "max_nodes", "max_grid_candidates", "max_batch_frames",
            "max_loads", "max_time_limit_ms")
    return Settings(**{k: getattr(settings, k) for k in keep}, workers=1)


def make_tasks(rec: Loaded, settings: Settings, svc: Service, chunk_frames: int,
               context: int) -> list[Task]:
    """The tasks of one loaded recording (several only for a long pooled one, as the
    solver's :func:`~rodforce.solver.methods.sequence_runner.plan_chunks` cuts it)."""
    settings = solve_settings(settings)
    if rec.kind == "frame":
        return [Task(rec.name, "frame", rec.data, settings)]
    body, data = rec.body, rec.data
    n = len(body.frames)
    problems = (frame_problem(svc, body, raw, f"frames[{i}]")[0]
                for i, raw in enumerate(body.frames))
    plan = plan_chunks(problems, n, body.tracking.to_solver(), chunk_frames, context)
    if plan is None:
        return [Task(rec.name, "sequence", data, settings)]
    shared = {k: v for k, v in data.items() if k != "frames"}
    return [Task(rec.name, "chunk", {**shared, "frames": data["frames"][c.first:c.last]},
                 settings, part=j, parts=len(plan), first=c.first, lo=c.lo, hi=c.hi,
                 total=n, grid=c.grid)
            for j, c in enumerate(plan)]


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

    return {"rodforce": package_version("rodforce"), "python": platform.python_version(),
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
        out["error"] = [problem_entry(exc.field, exc.problem, "value_error")]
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


def _solve_chunk(svc: Service, task: Task) -> tuple[list[dict], dict[int, LinkInput]]:
    """Frames ``[lo, hi)`` of a recording, answered by the sequence runner from its
    frames ``[first, last)`` on the recording's common grid, with the recording's frame
    indices. Track ids are not assigned here: ``links[i]`` is what the linker needs of
    frame ``i`` (a :class:`~rodforce.solver.methods.sequence_runner.LinkInput`, picklable),
    and :func:`join_parts` links the chunks once, in frame order."""
    body = SequenceRequest.model_validate(task.data)
    first = task.first
    bases, notes, problems = {}, {}, []
    for j, raw in enumerate(body.frames):
        i = first + j
        bases[i] = frame_base(i, raw)
        p, notes[i] = frame_problem(svc, body, raw, f"frames[{i}]")
        problems.append(p)
    runner = SequenceRunner(body.tracking.to_solver(), svc.estimate_fn, grid_mm=task.grid,
                            link_tracks=False)
    outcomes: list[FrameOutcome] = runner.solve(problems, first_index=first,
                                                keep=range(task.lo, task.hi),
                                                total=task.total)
    frames, links = [], {}
    for o in outcomes:
        if o.result is not None and o.link is not None:
            links[o.index] = o.link
        frames.append(render(svc, bases[o.index], o, notes[o.index], f"frames[{o.index}]",
                             None))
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
        ids = link.link(linker, fr["index"])
        for force, tid in zip(fr["forces"], ids, strict=True):
            force["track_id"] = int(tid)
    return frames
