"""Sequences as one solver object: :class:`SequenceRunner`.

A recorded run is ``runner.solve(problems)`` (each frame on the window of ``W`` frames
centred on it; the first and last frames take the first or last ``W``), a live source is
``runner.push(problem)`` (each frame on the last ``W`` frames up to it: what
``causal: true`` and ``/v1/stream`` give). ``/v1/estimate/sequence``, the stream, the
chunks of re-analysis and the library (``rodforce.track``, ``rodforce.Tracker``) all run
this class. It owns:

- **the mode**: the pooled window search (:mod:`rodforce.solver.methods.sequence`) when
  the first good frame asks for it (:func:`pooled`), else every frame solved alone by the
  single-frame estimate, with track ids;
- **preparing frames** on the common grid (the first good frame's,
  :func:`~rodforce.solver.methods.sequence_frames.prepare_frame`): each frame at most once,
  dropped as soon as no window still to be solved contains it;
- **placing windows** (:func:`centred_window`), and the chunks of a long recording
  (:func:`plan_chunks`);
- **the deadline**: a frame's pooled search (its own preparation included) stops at the
  frame's ``time_limit_ms``; the frame is then answered alone from its own grid costs
  (prepared already: up to two forces, polished, with intervals), and says so in
  ``Result.fallback`` and a warning. A pooled search that fails in any other way falls
  back to the single-frame estimate (its fallback chain, with what is left of
  :data:`DEADLINE_SLACK` × the limit); bad input is the frame's error, and nothing a
  frame raises stops the others;
- **the point order**: checked once per sequence, not once per frame
  (:class:`~rodforce.solver.methods.input_checks.OrderMemory`): frames solved one by
  one carry what the earlier ones settled, so that with known positions the other
  order is fitted only on the first frame and on frames that fit worse than the
  earlier ones did;
- **the tracks**: ids linked in frame order (:class:`~rodforce.solver.methods.tracks.TrackLinker`),
  or, for a chunk, what the linker needs of each frame (:class:`LinkInput`) so that the
  chunks are linked once.

Every answer is a function of the frames and the settings: preparing a frame depends on
that frame and the grid alone, and every cache is keyed by all it depends on, so that
the order in which targets are solved, and cutting a recording into chunks, change no
answer. (The point-order memory is no exception: it is read only with known positions,
whose frames are never pooled but solved one by one in frame order, and it changes
which fits are made, not the order a frame is read in; see its rule.)

Memory: a prepared frame holds its pair costs (M² numbers) and, when three forces may be
pooled, its grid system ((M·d)²)
(:func:`~rodforce.solver.methods.sequence_frames.frame_state_bytes`); a window holds
``W`` of them, and a recording at most ``2W``. A window whose frames would hold more
than :data:`MAX_WINDOW_STATE_BYTES` is refused (``InputError`` naming
``tracking.window_frames``) before any frame is solved.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from rodforce.errors import SOLVE_FAILURES, InputError
from rodforce.solver.methods.input_checks import OrderMemory, remembering
from rodforce.solver.methods.noise_recording import LiveNoise, asks_estimate
from rodforce.solver.methods.sequence import (
    MAX_POOLED_FORCES,
    Deadline,
    DeadlineExceeded,
    FrameAnswer,
    Tracking,
    decide,
    finish_frame,
)
from rodforce.solver.methods.sequence_frames import (
    FrameData,
    frame_state_bytes,
    prepare_frame,
)
from rodforce.solver.methods.tracks import Track, TrackLinker
from rodforce.solver.model.grid import grid_for_problem
from rodforce.solver.problem import Problem, Result

__all__ = ["DEADLINE_SLACK", "MAX_WINDOW_STATE_BYTES", "Chunk", "FrameOutcome",
           "LinkInput", "SequenceRunner", "centred_window", "chunk_spans", "plan_chunks",
           "pooled"]

DEADLINE_SLACK = 1.5
"""A frame may take up to this many times its ``time_limit_ms``, the fallback included."""
FALLBACK_MIN_SHARE = 0.1
"""The fallback gets what is left of the slack, but at least this share of the limit."""
MAX_WINDOW_STATE_BYTES = 128 * 2**20
"""The most a window's prepared frames may hold (bytes); see the module docstring. The
three-force search's paths over the window take about as much again while they run, so
a server's peak rises by about twice this for one stream at the largest window and grid
(``benchmarks/stream_memory.py``)."""


def pooled(problem: Problem) -> bool:
    """Whether a sequence of frames like ``problem`` is solved by the pooled search
    (``auto`` or ``global`` with unknown positions and at most three forces, not
    ``solver: scip``); the other settings solve each frame alone."""
    mf = problem.contacts.max_forces
    return (problem.method in ("auto", "global") and not problem.contacts.known_positions_mm
            and (mf is None or mf <= MAX_POOLED_FORCES)
            and (problem.solver or "").lower() != "scip")


def _three_forces(problem: Problem) -> bool:
    mf = problem.contacts.max_forces
    return mf is None or mf >= 3


def centred_window(rank: int, n_good: int, window_frames: int) -> tuple[int, int]:
    """The window ``[lo, hi)`` (ranks among the good frames) of the target of rank
    ``rank`` among ``n_good``: ``W`` frames centred on it (``W // 2`` before), shifted
    inside the recording at its ends."""
    half = window_frames // 2
    lo = max(0, min(rank - half, n_good - window_frames))
    return lo, min(n_good, lo + window_frames)


@dataclass(frozen=True)
class Chunk:
    """A part of a long recording: frames ``[first, last)`` are given to the runner,
    ``[lo, hi)`` are its answers; ``grid`` (M,) mm is the recording's common grid."""

    first: int
    lo: int
    hi: int
    last: int
    grid: np.ndarray | None


def chunk_spans(n: int, window_frames: int, chunk_frames: int, context: int
                ) -> list[tuple[int, int, int, int]]:
    """``(first, lo, hi, last)`` of each chunk of a recording of ``n`` frames (see
    :func:`plan_chunks`); one chunk ``(0, 0, n, n)`` when ``n <= chunk_frames`` or
    ``chunk_frames < 1``."""
    if chunk_frames < 1 or n <= chunk_frames:
        return [(0, 0, n, n)]
    k = math.ceil(n / chunk_frames)
    bounds = [j * n // k for j in range(k + 1)]
    before, after = max(context, window_frames), window_frames
    return [(max(0, a - before), a, b, min(n, b + after))
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def plan_chunks(problems: Iterable[Problem | Exception], n: int, tracking: Tracking,
                chunk_frames: int, context: int) -> list[Chunk] | None:
    """The chunks of a recording of ``n`` frames, or None when it is solved whole.

    Chunked: a pooled recording with centred windows of more than ``chunk_frames``
    frames, in ``ceil(n / chunk_frames)`` near-equal chunks, each with ``max(context,
    W)`` frames before it and ``W`` after it (a centred window reaches ``W // 2`` either
    side; the rest is room for bad frames). ``problems`` yields the frames' problems in
    order (an exception for an unreadable frame); only those up to the first that has a
    grid are read: it decides the mode and gives the common grid, which every chunk is
    then solved on. A recording whose first grid lies after the second chunk's first
    frame is solved whole.
    """
    tracking.validate()
    if tracking.causal:
        return None
    spans = chunk_spans(n, tracking.window_frames, chunk_frames, context)
    if len(spans) == 1:
        return None
    for i, p in enumerate(problems):
        if isinstance(p, Exception):
            continue
        if not pooled(p):
            return None
        try:
            grid = grid_for_problem(p)
        except SOLVE_FAILURES:  # InputError is a ValueError
            continue
        if spans[1][0] < i:
            return None
        return [Chunk(*s, grid=grid) for s in spans]
    return None


@dataclass(frozen=True)
class LinkInput:
    """What the track linker needs of a frame's forces (each (K,), in the result's
    order): ``s_mm``, side (2D: the sign of the normal part; 0 in 3D), magnitude (mN),
    and per force where its window placed it in earlier frames (None: no window)."""

    s_mm: tuple[float, ...]
    side: tuple[float, ...]
    magnitude_mN: tuple[float, ...]
    earlier: tuple[dict[int, float], ...] | None = None

    @classmethod
    def of(cls, result: Result, earlier: Sequence[dict[int, float]] | None = None
           ) -> LinkInput:
        return cls(tuple(float(f.s_mm) for f in result.forces),
                   tuple(float(np.sign(f.normal_mN)) if len(f.force_mN) == 2 else 0.0
                         for f in result.forces),
                   tuple(float(f.magnitude_mN) for f in result.forces),
                   None if earlier is None else tuple(earlier))

    def link(self, linker: TrackLinker, index: int) -> list[int]:
        """The track ids of the forces of frame ``index``, in order."""
        return linker.link(index, np.array(self.s_mm, dtype=float),
                           np.array(self.side, dtype=float),
                           np.array(self.magnitude_mN, dtype=float),
                           None if self.earlier is None else list(self.earlier))


@dataclass
class FrameOutcome:
    """One frame's answer: ``result``, or ``error`` (the exception that stopped it);
    ``link`` what its track ids are linked from (None for an error, or when the
    frames' positions were given: those are the tracks)."""

    index: int
    result: Result | None = None
    error: Exception | None = None
    link: LinkInput | None = None


class SequenceRunner:
    """Solve a sequence of frames of one instrument, sharing evidence across frames.

    Parameters
    ----------
    tracking : Tracking
        Window, causality and drift bound (validated here: ``InputError``).
    estimate_fn : callable, optional
        The single-frame estimate ``Problem -> Result`` (default
        :func:`rodforce.solver.methods.estimate.estimate`): frames not pooled, and the
        fallback.
    grid_mm : (M,) float array, optional
        The common candidate grid (mm); default: the first good frame's.
    link_tracks : bool
        Give the forces track ids (False: a chunk, linked by its caller from
        :attr:`FrameOutcome.link`).
    """

    def __init__(self, tracking: Tracking, estimate_fn: Callable[[Problem], Result] | None
                 = None, grid_mm: np.ndarray | None = None, link_tracks: bool = True) -> None:
        tracking.validate()
        self.tracking = tracking
        self._estimate_fn = estimate_fn
        self.grid_mm = None if grid_mm is None else np.asarray(grid_mm, dtype=float)
        self.link_tracks = link_tracks
        self.linker = TrackLinker(tracking.max_drift_mm_per_frame)
        self.pooled: bool | None = None
        self._three_forces = True
        self._window: list[FrameData] = []  # push: the last good frames
        self._next_index = 0
        self._refused: InputError | None = None  # settings no window can hold
        self._live_noise: LiveNoise | None = None  # push: frames asking for an estimate
        self.order = OrderMemory()  # push: the point order as the frames so far settled it

    @property
    def tracks(self) -> list[Track]:
        """The tracks linked so far."""
        return self.linker.tracks

    # ------------------------------------------------------------------ the two faces

    def push(self, problem: Problem | Exception, index: int | None = None) -> FrameOutcome:
        """The answer of the next frame of a live source, from it and the last frames.

        ``index`` is its position in the sequence (default: one after the previous);
        frames skipped by a source that fell behind leave gaps, which the drift bound
        scales with. ``problem`` may be the exception of a frame that could not be
        read: it is that frame's outcome.

        The frames are checked for their point order once, not each: the point-order
        check of known positions fits the other order only until the frames have settled
        it, and again for a frame that fits worse than they did
        (:class:`~rodforce.solver.methods.input_checks.OrderMemory` states the rule)."""
        index = self._next_index if index is None else int(index)
        self._next_index = index + 1
        with remembering(self.order):
            return self._push(index, problem)

    def _push(self, index: int, problem: Problem | Exception) -> FrameOutcome:
        """:meth:`push` with the point-order memory in place."""
        if asks_estimate(problem):
            self._live_noise = self._live_noise or LiveNoise()
            problem = self._live_noise.stated(problem)
        try:
            out = self._start(index, problem)
        except InputError as exc:  # settings refused: every frame's error
            return FrameOutcome(index, error=exc)
        if out is not None:
            return out
        if not self.pooled:
            return self._linked(self._alone(index, problem))
        start = time.perf_counter()
        fd = self._prepare(index, problem)
        if isinstance(fd, Exception):
            return FrameOutcome(index, error=fd)
        self._window = (self._window + [fd])[-self.tracking.window_frames:]
        return self._linked(self._answer(self._window, len(self._window) - 1, problem, None,
                                         start))

    def solve(self, problems: Sequence[Problem | Exception], *, first_index: int = 0,
              keep: range | None = None, total: int | None = None,
              order: Iterable[int] | None = None) -> list[FrameOutcome]:
        """The answers of a recording (``causal``: each as :meth:`push` gives it).

        Parameters
        ----------
        problems : sequence of Problem or Exception
            The frames in time order (an exception for a frame that could not be read).
        first_index : int
            Sequence index of ``problems[0]`` (a chunk of a longer recording).
        keep : range, optional
            Sequence indices to answer (default: all of ``problems``).
        total : int, optional
            Frames in the whole recording (default: those given); a kept frame whose
            centred window is cut by the end of ``problems`` before the recording's end
            says so in a warning.
        order : iterable of int, optional
            Sequence indices in the order to solve them (default: increasing); the
            answers do not depend on it.

        Returns
        -------
        list of FrameOutcome
            One per kept frame, in frame order.
        """
        n = len(problems)
        keep = range(first_index, first_index + n) if keep is None else keep
        first = next((p for p in problems if not isinstance(p, Exception)), None)
        if first is not None:
            self._start(first_index, first)  # the mode; settings refused: the recording's
        if self.tracking.causal or not self.pooled:  # frame by frame, as a live source
            outs = [self.push(p, first_index + k) for k, p in enumerate(problems)]
            return [o for o in outs if o.index in keep]
        run = _Recording(self, problems, first_index, total or first_index + n)
        targets = list(keep) if order is None else [int(i) for i in order]
        if sorted(targets) != list(keep):
            raise ValueError("order must hold every kept index once")
        outcomes = {i: run.answer(i, targets[k + 1:]) for k, i in enumerate(targets)}
        return [self._linked(outcomes[i]) for i in keep]

    # ------------------------------------------------------------------ shared steps

    def _start(self, index: int, problem: Problem | Exception) -> FrameOutcome | None:
        """Decide the mode on the first good frame; an outcome for an unreadable one.
        Raises ``InputError`` when the settings make windows too large to hold."""
        if self._refused is not None:
            raise self._refused
        if isinstance(problem, Exception):
            return FrameOutcome(index, error=problem)
        if self.pooled is None:
            self.pooled = pooled(problem)
            self._three_forces = _three_forces(problem)
        if self.pooled and self.grid_mm is None:
            try:
                problem.validate()
                self.grid_mm = grid_for_problem(problem)
            except Exception as exc:  # the grid comes from the next good frame
                return FrameOutcome(index, error=exc)
            try:
                self._check_window_state(problem)
            except InputError as exc:
                self._refused = exc
                raise
        return None

    def _check_window_state(self, problem: Problem) -> None:
        W = self.tracking.window_frames
        M, d = len(self.grid_mm), int(np.shape(problem.points_mm)[1])
        per = frame_state_bytes(M, d, self._three_forces)
        if W * per > MAX_WINDOW_STATE_BYTES:
            fit = max(1, MAX_WINDOW_STATE_BYTES // per)
            what = "three pooled forces" if self._three_forces else "pooled forces"
            raise InputError("tracking.window_frames",
                             f"a window of {W} frames on {M} grid candidates in {d}D with "
                             f"{what} would hold {W * per / 2**20:.0f} MiB of search state "
                             f"(at most {MAX_WINDOW_STATE_BYTES // 2**20} MiB): use at "
                             f"most {fit} frames, a coarser contacts.grid_spacing_mm, a "
                             "shorter contacts.search_range_mm, or contacts.max_forces 2")

    @property
    def estimate_fn(self) -> Callable[[Problem], Result]:
        if self._estimate_fn is None:
            from rodforce.solver.methods.estimate import estimate

            self._estimate_fn = estimate
        return self._estimate_fn

    def _prepare(self, index: int, problem: Problem) -> FrameData | Exception:
        try:
            return prepare_frame(index, problem, self.grid_mm, self._three_forces)
        except Exception as exc:  # this frame's error; the others go on
            return exc

    def _alone(self, index: int, problem: Problem) -> FrameOutcome:
        """A frame of a sequence that is not pooled: the single-frame estimate."""
        try:
            res = self.estimate_fn(problem)
        except Exception as exc:
            return FrameOutcome(index, error=exc)
        res.warnings.append(f"tracking: method {res.method!r} solves each frame alone; "
                            "only 'auto' and 'global' pool the frames' evidence")
        if problem.contacts.known_positions_mm:  # the given positions are the tracks
            for k, f in enumerate(sorted(res.forces, key=lambda f: f.s_mm)):
                f.track_id = k + 1
            return FrameOutcome(index, res)
        return FrameOutcome(index, res, link=LinkInput.of(res))

    def _answer(self, frames: list[FrameData], target: int, problem: Problem,
                cache: dict | None, start: float) -> FrameOutcome:
        """The pooled answer of ``frames[target]``, or the fallback's within the
        deadline; ``start`` (on :func:`time.perf_counter`'s clock) is when this frame's
        own work began, its preparation included."""
        fd = frames[target]
        limit = problem.time_limit_ms
        deadline = Deadline(None if limit is None else start + limit * 1e-3)
        try:
            deadline.check()
            choice = decide(frames, target, self.tracking.max_drift_mm_per_frame, cache,
                            deadline)
            answer: FrameAnswer = finish_frame(frames, target, choice, self.tracking,
                                               start, deadline)
        except InputError as exc:
            return FrameOutcome(fd.index, error=exc)
        except DeadlineExceeded:
            spent = (time.perf_counter() - start) * 1e3
            return self._alone_in_time(fd, problem, start,
                                       f"the pooled window search reached time_limit_ms "
                                       f"({limit:g} ms) after {spent:.0f} ms")
        except Exception as exc:  # a failed search: the frame alone still has an answer
            return self._fallback(fd.index, problem, start,
                                  f"the pooled window search failed ({type(exc).__name__}: "
                                  f"{str(exc)[:200]})", "failed")
        res = answer.result
        res.time_ms = (time.perf_counter() - start) * 1e3
        return FrameOutcome(fd.index, res, link=LinkInput.of(res, answer.earlier))

    def _alone_in_time(self, fd: FrameData, problem: Problem, start: float,
                       why: str) -> FrameOutcome:
        """The frame out of time answered alone from what its preparation holds: the
        best support of up to two forces on its own grid costs (a window of one frame),
        polished and fitted with its intervals. The single-frame estimate would search
        the frame again from the start (a 3D frame's search takes longer than most
        limits); this reuses the costs already paid for."""
        try:
            choice = decide([fd], 0, self.tracking.max_drift_mm_per_frame, None,
                            max_forces=2)
            res = finish_frame([fd], 0, choice, self.tracking, start).result
        except InputError as exc:
            return FrameOutcome(fd.index, error=exc)
        except Exception as exc:
            return self._fallback(fd.index, problem, start, f"{why}; alone: "
                                  f"{type(exc).__name__}: {str(exc)[:200]}", "failed")
        method = "sequence (this frame alone, up to two forces)"
        res.fallback = {"method": method, "reason": why, "kind": "time_limit"}
        res.warnings.append(f"solver: {why}; this frame was solved alone on its own grid "
                            "costs, with up to two forces (solver.fallback)")
        res.time_ms = (time.perf_counter() - start) * 1e3
        return FrameOutcome(fd.index, res, link=LinkInput.of(res))

    def _fallback(self, index: int, problem: Problem, start: float, why: str,
                  kind: str) -> FrameOutcome:
        limit = problem.time_limit_ms
        if limit is not None:
            left = DEADLINE_SLACK * limit - (time.perf_counter() - start) * 1e3
            problem = dataclasses.replace(problem, time_limit_ms=max(
                left, FALLBACK_MIN_SHARE * limit))
        try:
            res = self.estimate_fn(problem)
        except Exception as exc:
            exc.add_note(f"fallback after: {why}")
            return FrameOutcome(index, error=exc)
        res.fallback = {"method": res.method, "reason": why, "kind": kind}
        res.warnings.append(f"solver: {why}; this frame was solved alone by "
                            f"{res.method!r} (solver.fallback)")
        res.time_ms = (time.perf_counter() - start) * 1e3
        return FrameOutcome(index, res, link=LinkInput.of(res))

    def _linked(self, out: FrameOutcome) -> FrameOutcome:
        if self.link_tracks and out.result is not None and out.link is not None:
            ids = out.link.link(self.linker, out.index)
            for f, tid in zip(out.result.forces, ids, strict=True):
                f.track_id = tid
        return out


class _Recording:
    """One :meth:`SequenceRunner.solve` of a recording with centred windows: frames
    prepared in order as windows need them, and dropped when no target still to be
    solved can need them."""

    def __init__(self, runner: SequenceRunner, problems: Sequence[Problem | Exception],
                 first_index: int, total: int) -> None:
        self.runner, self.problems = runner, problems
        self.first, self.total = first_index, total
        self.W = runner.tracking.window_frames
        self.frames: dict[int, FrameData | Exception | None] = {}  # None: dropped
        self.good: list[int] = []  # sequence indices of the good frames so far
        self.rank: dict[int, int] = {}
        self.next = first_index  # next index to prepare
        self.windows: dict = {}  # decide's cache

    def _advance(self) -> None:
        i = self.next
        self.next += 1
        p = self.problems[i - self.first]
        if isinstance(p, Exception):
            self.frames[i] = p
            return
        out = self.runner._start(i, p)
        fd = out.error if out is not None else self.runner._prepare(i, p)
        self.frames[i] = fd
        if isinstance(fd, FrameData):
            self.rank[i] = len(self.good)
            self.good.append(i)

    @property
    def _end(self) -> int:
        return self.first + len(self.problems)

    def answer(self, i: int, later: list[int]) -> FrameOutcome:
        """Frame ``i``'s outcome; ``later``: the targets still to be solved after it."""
        while self.next <= i:
            self._advance()
        fd = self.frames[i]
        if isinstance(fd, Exception):
            return FrameOutcome(i, error=fd)
        if fd is None:
            raise RuntimeError(f"frame {i} was dropped before its window was solved")
        r = self.rank[i]
        while self.next < self._end and len(self.good) < max(r - self.W // 2, 0) + self.W:
            self._advance()
        lo, hi = centred_window(r, len(self.good), self.W)
        window = [self.frames[j] for j in self.good[lo:hi]]
        if any(f is None for f in window):
            raise RuntimeError(f"a frame of frame {i}'s window was dropped")
        # The frame's own time: its preparation (whenever it ran) and its search; the
        # other frames' preparations are theirs.
        start = time.perf_counter() - fd.prep_ms * 1e-3
        out = self.runner._answer(window, r - lo, self.problems[i - self.first],
                                  self.windows, start)
        if out.result is not None and self._cut(r):
            out.result.warnings.append(
                "reanalyze: this frame's window was cut at a chunk edge (bad frames in "
                "the chunk's context); rerun with a larger --chunk-context")
        self._drop(later)
        return out

    def _cut(self, r: int) -> bool:
        """Whether the centred window of rank ``r`` would reach past this part of a
        longer recording."""
        half = self.W // 2
        return (r - half < 0 < self.first) or (
            r - half > len(self.good) - self.W and self._end < self.total)

    def _drop(self, later: list[int]) -> None:
        """Drop the frames no later target's window can contain: a window holds its
        target, so it starts at most ``W − 1`` good frames before it."""
        if not later:
            self.frames = {k: (None if isinstance(v, FrameData) else v)
                           for k, v in self.frames.items()}
            self.windows.clear()
            return
        lowest = min(later)
        bound = self.rank.get(lowest)
        if bound is None:  # not prepared yet, or a bad frame: at least the good so far
            bound = sum(1 for j in self.good if j < lowest)
        keep_from = bound - (self.W - 1)
        if keep_from <= 0:
            return
        cutoff = self.good[keep_from] if keep_from < len(self.good) else self.next
        for j in self.good[:keep_from]:
            self.frames[j] = None
        for key in [k for k in self.windows if k[0][0] < cutoff]:
            del self.windows[key]

