"""Running the ``sequence`` method over a recording or a live stream.

A recording (``causal: false``) is prepared frame by frame
(:func:`prepare_frames`, each frame warm-started from the previous one) and every frame
solved on its centred window (:func:`solve_targets`, a window's paths shared by its
targets); a live stream (``causal: true``) pushes one frame at a time into a
:class:`SequenceState`, whose window is its last frames. Track ids are assigned frame by
frame in both (:func:`assign_tracks`, :mod:`rodforce.solver.methods.tracks`).
:class:`SequenceSession` and :func:`estimate_sequence` are the entry points; they solve
each frame alone (and only number the tracks) when the frames are not pooled
(:func:`pooled`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from rodforce.errors import InputError
from rodforce.solver.methods.sequence import (
    MAX_POOLED_FORCES,
    Tracking,
    WindowChoice,
    decide,
    finish_frame,
)
from rodforce.solver.methods.sequence_frames import FrameData, prepare_frame
from rodforce.solver.methods.tracks import TrackLinker
from rodforce.solver.model.grid import grid_for_problem
from rodforce.solver.problem import Result

__all__ = ["CommonGrid", "SequenceSession", "SequenceState", "assign_tracks", "earlier",
           "link_inputs",
           "estimate_sequence", "pooled", "prepare_frames", "solve_sequence", "solve_targets"]


class CommonGrid:
    """The candidate grid of a sequence: the first frame's (every frame is solved on it)."""

    def __init__(self) -> None:
        self.grid: np.ndarray | None = None

    def __call__(self, problem) -> np.ndarray:
        if self.grid is None:
            self.grid = grid_for_problem(problem)
        return self.grid


@dataclass
class SequenceState:
    """A causal sequence, frame by frame (a live stream): the last frames and the tracks.

    ``push(index, problem)`` solves the frame at sequence position ``index`` from it and
    the window's earlier frames and returns its result with track ids.
    """

    tracking: Tracking
    grid_for: Callable = field(default_factory=CommonGrid)
    window: list[FrameData] = field(default_factory=list)
    linker: TrackLinker | None = None

    def __post_init__(self) -> None:
        self.linker = TrackLinker(self.tracking.max_drift_mm_per_frame)

    def push(self, index: int, problem) -> Result:
        t0 = time.perf_counter()
        warm = self.window[-1].own_s_mm if self.window else None
        fd = prepare_frame(index, problem, self.grid_for(problem), warm)
        self.window = (self.window + [fd])[-self.tracking.window_frames:]
        frames = [f for f in self.window if len(f.grid) == len(fd.grid)
                  and np.array_equal(f.grid, fd.grid)]
        choice = decide(frames, len(frames) - 1, self.tracking.max_drift_mm_per_frame)
        result = finish_frame(frames, len(frames) - 1, choice, self.tracking, t0)
        assign_tracks(self.linker, index, result, earlier(choice, frames, len(frames) - 1))
        return result


def earlier(choice: WindowChoice, frames: list[FrameData], target: int) -> list:
    """Per force of the target (in order of ``s``), where the window places the same
    contact in the earlier frames of its span: ``{frame index: s_mm}``."""
    grid = frames[target].grid
    out = [{frames[n].index: float(grid[idx]) for n, idx in span if n < target}
           for span in choice.spans]
    # the result's forces are sorted by s; the spans follow the support's order
    order = np.argsort([grid[dict(sp)[target]] for sp in choice.spans], kind="stable")
    return [out[k] for k in order]


def link_inputs(result: Result) -> tuple[list[float], list[float], list[float]]:
    """What the linker needs of a result's forces: ``s_mm``, side (2D: sign of the normal
    part; 0 in 3D) and magnitude (mN), each (K,)."""
    return ([float(f.s_mm) for f in result.forces],
            [float(np.sign(f.normal_mN)) if len(f.force_mN) == 2 else 0.0
             for f in result.forces],
            [float(f.magnitude_mN) for f in result.forces])


def assign_tracks(linker: TrackLinker, index: int, result: Result,
                  earlier_s: list | None = None) -> None:
    """Give the result's forces their track ids (in place); ``earlier_s`` (per force,
    :func:`earlier`) lets the window's own association link them."""
    s, side, mag = (np.array(v, dtype=float) for v in link_inputs(result))
    for f, tid in zip(result.forces, linker.link(index, s, side, mag, earlier_s), strict=True):
        f.track_id = tid


def solve_sequence(problems: Iterable, tracking: Tracking, grid_for: Callable | None = None
                   ) -> tuple[list[Result | Exception], TrackLinker]:
    """Solve a recorded sequence; one result (or the exception of a bad frame) per frame.

    ``problems`` yields each frame's :class:`~rodforce.solver.problem.Problem` (or an
    exception for a frame that could not be read); ``grid_for(problem)`` gives the
    common candidate grid (M,) mm.
    """
    tracking.validate()
    grid_for = grid_for or CommonGrid()
    items = list(problems)
    if tracking.causal:
        state = SequenceState(tracking, grid_for)
        out: list[Result | Exception] = []
        for i, p in enumerate(items):
            out.append(p if isinstance(p, Exception) else _guard(state.push, i, p))
        return out, state.linker
    prepared = prepare_frames(dict(enumerate(items)), grid_for)
    linker = TrackLinker(tracking.max_drift_mm_per_frame)
    out = []
    for i, (res, early) in solve_targets(prepared, tracking, range(len(items))).items():
        if isinstance(res, Result):
            assign_tracks(linker, i, res, early)
        out.append(res)
    return out, linker


def prepare_frames(items: dict[int, object], grid_for: Callable
                   ) -> dict[int, FrameData | Exception]:
    """Every frame of ``items`` ({sequence index: problem or exception}, in order)
    prepared on the common grid, each warm-started from the previous good frame."""
    prepared: dict[int, FrameData | Exception] = {}
    warm = None
    for i, p in items.items():
        prepared[i] = p if isinstance(p, Exception) else _guard(
            lambda i_, p_, w_=warm: prepare_frame(i_, p_, grid_for(p_), w_), i, p)
        if isinstance(prepared[i], FrameData):
            warm = prepared[i].own_s_mm
    return prepared


def solve_targets(prepared: dict[int, FrameData | Exception], tracking: Tracking,
                  targets: Iterable[int]) -> dict[int, tuple[Result | Exception, list | None]]:
    """The result of each target frame (in order) on its centred window of the good
    frames of ``prepared``, with what :func:`assign_tracks` needs of its window
    (:func:`earlier`); track ids are not assigned (a caller that splits a long recording
    links them once, in frame order). A window's paths are shared by its targets."""
    good = [i for i, fd in prepared.items() if isinstance(fd, FrameData)]
    where = {i: k for k, i in enumerate(good)}
    W, half = tracking.window_frames, tracking.window_frames // 2
    windows: dict = {}
    out: dict[int, tuple[Result | Exception, list | None]] = {}
    for i in targets:
        fd = prepared[i]
        if not isinstance(fd, FrameData):
            out[i] = (fd, None)
            continue
        t0 = time.perf_counter()
        lo = max(0, min(where[i] - half, len(good) - W))
        frames = [prepared[j] for j in good[lo:lo + W]
                  if np.array_equal(prepared[j].grid, fd.grid)]
        target = frames.index(fd)

        def run(frames=frames, target=target, t0=t0, fd=fd) -> tuple[Result, list]:
            choice = decide(frames, target, tracking.max_drift_mm_per_frame, windows)
            res = finish_frame(frames, target, choice, tracking, t0)
            res.time_ms += fd.prep_ms
            return res, earlier(choice, frames, target)

        res = _guard(lambda _i, _p: run(), i, None)
        out[i] = res if isinstance(res, tuple) else (res, None)
    return out


def _guard(fn, i, p):
    """Run a frame's step; bad input or a failed solve becomes that frame's entry."""
    try:
        return fn(i, p)
    except (InputError, ArithmeticError, RuntimeError, ValueError) as exc:
        return exc


def pooled(problem) -> bool:
    """Whether a sequence of frames like ``problem`` is solved by the pooled search
    (``auto`` or ``global`` with unknown positions and at most three forces); the other
    methods solve each frame alone and only number the tracks."""
    mf = problem.contacts.max_forces
    return (problem.method in ("auto", "global") and not problem.contacts.known_positions_mm
            and (mf is None or mf <= MAX_POOLED_FORCES)
            and (problem.solver or "").lower() != "scip")


class SequenceSession:
    """A causal sequence frame by frame: what ``causal: true`` and ``/v1/stream`` run.

    The first good frame decides the mode (:func:`pooled`): the pooled window search
    (:class:`SequenceState`), or ``estimate_fn`` (default
    :func:`rodforce.solver.methods.estimate.estimate`) on each frame alone with track ids
    (a method other than ``auto``/``global``, known positions, more than three forces,
    or ``solver: scip``).
    """

    def __init__(self, tracking: Tracking, estimate_fn: Callable | None = None) -> None:
        tracking.validate()
        self.tracking = tracking
        self.estimate_fn = estimate_fn
        self.state: SequenceState | None = None
        self.linker = TrackLinker(tracking.max_drift_mm_per_frame)
        self.pooled: bool | None = None

    def push(self, index: int, problem) -> Result | Exception:
        """The result of the frame at sequence position ``index`` (or its exception)."""
        if isinstance(problem, Exception):
            return problem
        if self.pooled is None:
            self.pooled = pooled(problem)
            if self.pooled:
                self.state = SequenceState(self.tracking)
                self.linker = self.state.linker
        if self.pooled:
            return _guard(self.state.push, index, problem)
        return _guard(self._alone, index, problem)

    def _alone(self, index: int, problem) -> Result:
        fn = self.estimate_fn
        if fn is None:
            from rodforce.solver.methods.estimate import estimate as fn
        res = fn(problem)
        if problem.contacts.known_positions_mm:  # the given positions are the tracks
            for k, f in enumerate(sorted(res.forces, key=lambda f: f.s_mm)):
                f.track_id = k + 1
        else:
            assign_tracks(self.linker, index, res)
        res.warnings.append(f"tracking: method {res.method!r} solves each frame alone; "
                            "only 'auto' and 'global' pool the frames' evidence")
        return res


def estimate_sequence(problems: list, tracking: Tracking, estimate_fn: Callable | None = None
                      ) -> tuple[list[Result | Exception], TrackLinker]:
    """A recorded sequence's results, one per frame (a bad frame's exception in its place),
    and the tracks: the centred-window pooled search (:func:`solve_sequence`) unless
    ``tracking.causal`` or the frames are not pooled, else :class:`SequenceSession`."""
    tracking.validate()
    first = next((p for p in problems if not isinstance(p, Exception)), None)
    if first is not None and pooled(first) and not tracking.causal:
        return solve_sequence(problems, tracking)
    session = SequenceSession(tracking, estimate_fn)
    return [session.push(i, p) for i, p in enumerate(problems)], session.linker
