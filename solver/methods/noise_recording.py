"""The error model of an imaging chain, estimated once from many of its frames.

``recording_noise(problems)`` solves each frame under white noise (as
:func:`rodforce.solver.methods.estimate.estimate` does by default), takes its forces and
fitted shape as that frame's evidence, and pools REML over the frames
(:mod:`rodforce.solver.model.noise_pool`). The result is meant to be stated on the frames
(``centerline.error_model``): on a recording (``/v1/estimate/sequence`` and
``rodforce.track`` with ``{"kernel": "estimate"}``) or, measured once on a chain's
frames, on every later frame of that chain. A live source (``/v1/stream``,
``rodforce.Tracker``) pools causally over its latest frames (:class:`LiveNoise`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from rodforce.errors import SOLVE_FAILURES, InputError
from rodforce.solver.methods.estimate import estimate_with_model
from rodforce.solver.methods.noise import result_evidence
from rodforce.solver.model.noise_pool import FrameEvidence, pooled_noise
from rodforce.solver.problem import NoiseModel, Problem

MAX_FRAMES = 32
"""Frames the pooled estimate uses at most (evenly spread over the recording)."""


def frame_evidence(problem: Problem) -> FrameEvidence:
    """One frame's evidence: its white-noise answer's forces on its fitted shape
    (:func:`rodforce.solver.methods.noise.result_evidence`)."""
    result, model = estimate_with_model(replace(problem, error_model=None))
    R, A, tau = result_evidence(model, result)
    return FrameEvidence(R, A, model.N, model.s, tau)


def recording_noise(problems: Sequence[Problem], max_frames: int = MAX_FRAMES) -> NoiseModel:
    """The error model shared by ``problems`` (at most ``max_frames`` of them, evenly
    spread), pooled by REML.

    Raises
    ------
    rodforce.errors.InputError
        A frame's bad input, as :func:`estimate` raises it.
    ValueError
        No frames.
    """
    if not problems:
        raise ValueError("no frames to estimate an error model from")
    idx = np.unique(np.linspace(0, len(problems) - 1, min(len(problems), max_frames))
                    .round().astype(int))
    evidence = []
    for i in idx:
        try:
            evidence.append(frame_evidence(problems[i]))
        except SOLVE_FAILURES:  # a frame that cannot be solved says nothing of the error
            continue
    if not evidence:
        raise ValueError("no frame of the recording could be solved to estimate its error "
                         "model")
    return pooled_noise(evidence)


def asks_estimate(problem: object) -> bool:
    """Whether ``problem`` (a :class:`Problem` or a frame's input error) asks for the
    error model to be estimated (``centerline.error_model: {"kernel": "estimate"}``)."""
    return (isinstance(problem, Problem) and problem.error_model is not None
            and problem.error_model.get("kernel") == "estimate")


def with_recording_noise(problems: list) -> list:
    """``problems`` with every frame that asks for an estimate given the recording's
    pooled error model instead (``fit.error_model.source`` then says ``estimated``);
    other entries (stated models, a frame's input error) unchanged. The pooled model is
    estimated from the frames that ask for it.

    Raises
    ------
    rodforce.errors.InputError
        ``centerline.error_model`` when no such frame can be solved.
    """
    asking = [p for p in problems if asks_estimate(p)]
    if not asking:
        return problems
    try:
        stated = recording_noise(asking).to_request()
    except ValueError as exc:
        raise InputError("centerline.error_model", str(exc)) from None
    return [replace(p, error_model=stated) if asks_estimate(p) else p for p in problems]


LIVE_FRAMES = 16
"""Frames a live source's error model pools at most (the latest ones)."""


class LiveNoise:
    """The error model of a live source, pooled causally over its latest frames.

    Each frame that asks for an estimate adds its own evidence (a white-noise solve) and
    is given the model pooled over the last :data:`LIVE_FRAMES` frames (itself included;
    one REML pass over the frames' own supports). The first frames carry little evidence:
    their models are the least sure.
    """

    def __init__(self, frames: int = LIVE_FRAMES) -> None:
        self.evidence: deque[FrameEvidence] = deque(maxlen=int(frames))

    def stated(self, problem: Problem | Exception) -> Problem | Exception:
        """``problem`` with the pooled model stated when it asks for an estimate;
        anything else unchanged (a frame that cannot be solved keeps its request, and
        the runner reports its error)."""
        if not asks_estimate(problem):
            return problem
        try:
            self.evidence.append(frame_evidence(problem))
        except SOLVE_FAILURES:
            return problem
        model = pooled_noise(list(self.evidence), rounds=1)
        return replace(problem, error_model=model.to_request())
