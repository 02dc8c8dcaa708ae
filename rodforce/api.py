"""The library entry point: :func:`estimate` on a NumPy array, settings as in a request.

The settings are the request's own (see the service documentation), as keyword
arguments: ``anchor``, ``contacts``, ``friction``, ``smoothing`` as dicts with the
request's keys, ``method``, ``solver``, ``time_limit_ms`` as values. Every number is
checked as the HTTP service checks it; bad input raises
:class:`rodforce.errors.InputError` naming the field.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from rodforce.errors import InputError
from rodforce.solver.methods.estimate import estimate as _estimate
from rodforce.solver.problem import Anchor, Contacts, Friction, Problem, Result, Smoothing

_SECTIONS = {"anchor": Anchor, "contacts": Contacts, "friction": Friction,
             "smoothing": Smoothing}
_VALUES = ("method", "solver", "time_limit_ms", "order", "instrument_length_mm",
           "error_model")


def _section(name: str, value: Any) -> Any:
    cls = _SECTIONS[name]
    if isinstance(value, cls):
        return value
    if not isinstance(value, Mapping):
        raise InputError(name, f"must be a dict of settings, got {type(value).__name__}")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(value) - known)
    if unknown:
        raise InputError(f"{name}.{unknown[0]}", "unknown setting (one of "
                                                 f"{', '.join(sorted(known))})")
    kw = dict(value)
    for key in ("position_mm", "tangent"):
        if kw.get(key) is not None:
            kw[key] = np.asarray(kw[key], dtype=float)
    for key in ("known_positions_mm", "search_range_mm"):
        if kw.get(key) is not None:
            kw[key] = tuple(float(v) for v in kw[key])
    return cls(**kw)


def stiffness_table(bending_stiffness_Nmm2: float | Sequence[Sequence[float]]) -> np.ndarray:
    """EI as the (m, 2) table ``[s_mm, EI_Nmm2]`` (a number: one row at the tip)."""
    if np.ndim(bending_stiffness_Nmm2) == 0:
        return np.array([[0.0, float(bending_stiffness_Nmm2)]])
    return np.asarray(bending_stiffness_Nmm2, dtype=float)


def make_problem(points_mm: np.ndarray, bending_stiffness_Nmm2: float | Sequence[Sequence[float]],
                 known_positions_mm: Sequence[float] | None = None, *,
                 rest_points_mm: np.ndarray | None = None, **settings: Any) -> Problem:
    """The :class:`~rodforce.solver.problem.Problem` that :func:`estimate` solves."""
    unknown = sorted(set(settings) - set(_SECTIONS) - set(_VALUES))
    if unknown:
        raise InputError(unknown[0], "unknown setting (one of "
                                     f"{', '.join(sorted([*_SECTIONS, *_VALUES]))})")
    parts = {k: _section(k, v) for k, v in settings.items() if k in _SECTIONS}
    if known_positions_mm is not None:
        contacts = parts.get("contacts", Contacts())
        parts["contacts"] = dataclasses.replace(
            contacts, known_positions_mm=tuple(float(s) for s in known_positions_mm))
    try:
        points = np.asarray(points_mm, dtype=float)
    except (TypeError, ValueError):
        raise InputError("centerline.points", "must be an (n, 2) or (n, 3) array of "
                                              "numbers (mm)") from None
    return Problem(
        points_mm=points, stiffness_table=stiffness_table(bending_stiffness_Nmm2),
        rest_points_mm=None if rest_points_mm is None else np.asarray(rest_points_mm, float),
        **parts, **{k: settings[k] for k in _VALUES if k in settings},
    )


def estimate(points_mm: np.ndarray, bending_stiffness_Nmm2: float | Sequence[Sequence[float]],
             known_positions_mm: Sequence[float] | None = None, **settings: Any) -> Result:
    """Estimate the contact forces on one frame.

    Parameters
    ----------
    points_mm : array_like, shape (n, d)
        Centerline points in mm, d in {2, 3}, ordered from the distal tip to the base
        (or pass ``order="base_to_tip"``, or ``order="auto"`` to decide from the data).
    bending_stiffness_Nmm2 : float or array_like, shape (m, 2)
        EI in N·mm², or rows ``[s_mm, EI_Nmm2]`` piecewise linear in s from the tip.
    known_positions_mm : sequence of float, optional
        Contact arclengths from the tip (mm); given, ``method="auto"`` fits them
        (``known``), else the positions are searched.
    **settings
        ``anchor``, ``contacts``, ``friction``, ``smoothing`` (dicts with the request's
        keys, e.g. ``friction={"coefficient": 0.2, "sliding": "inserting"}``),
        ``method``, ``solver``, ``time_limit_ms``, ``order``, ``instrument_length_mm``,
        ``error_model`` (the request's ``centerline.error_model``, e.g. what
        :func:`estimate_error_model` returns); ``rest_points_mm`` (r, d) for a
        pre-shaped instrument.

    Returns
    -------
    Result
        ``.forces``: list of :class:`~rodforce.solver.problem.Force` (``s_mm``,
        ``force_mN`` (d,), ``normal_mN``, ``tangential_mN``, ``ci95_range_mN``,
        ``s_ci95_range_mm``); ``.rms_residual_mm``, ``.status``, ``.warnings``;
        ``.to_dict()`` gives the service's reply.

    Raises
    ------
    rodforce.errors.InputError
        Bad input; ``.field`` names the setting.

    Examples
    --------
    >>> import numpy as np, rodforce
    >>> s = np.linspace(0.0, 200.0, 400)
    >>> straight = np.stack([s, np.zeros_like(s)], axis=1)
    >>> rodforce.estimate(straight, 600.0, [50.0]).forces[0].magnitude_mN < 1.0
    True
    """
    return _estimate(make_problem(points_mm, bending_stiffness_Nmm2, known_positions_mm,
                                  **settings))


def estimate_error_model(frames: Sequence[np.ndarray],
                         bending_stiffness_Nmm2: float | Sequence[Sequence[float]],
                         known_positions_mm: Sequence[Sequence[float]] | None = None,
                         **settings: Any) -> dict:
    """The error model of an imaging chain, pooled by REML over its frames.

    Each frame is solved under white noise; its forces and fitted shape are that frame's
    evidence, and the kernel, correlation length and correlated-to-white ratio are shared
    by all frames (docs/method.md, "The error model"). State the result on later frames
    of the same chain: ``estimate(points, ei, error_model=model)``.

    Parameters
    ----------
    frames : sequence of array_like, each (n, d)
        Centerlines (mm) of one imaging chain, tip first (at most 32 are used, evenly
        spread); the more frames and the more their contacts differ, the better.
    bending_stiffness_Nmm2, **settings
        As :func:`estimate`, the same for every frame.
    known_positions_mm : sequence of sequence of float, optional
        Each frame's contact arclengths (mm) where they are known: the estimate is then
        free of the forces a search would fit to the error.

    Returns
    -------
    dict
        ``{kernel, white_mm, correlated_mm, correlation_length_mm, source: "estimated"}``
        (``kernel`` ``white`` when no correlated part is significant).

    Raises
    ------
    rodforce.errors.InputError
        A frame's bad input, or no frame that could be solved (``frames``).
    """
    from rodforce.solver.methods.noise_recording import recording_noise

    if not len(frames):
        raise InputError("frames", "at least one frame is needed")
    if known_positions_mm is not None and len(known_positions_mm) != len(frames):
        raise InputError("known_positions_mm", "one list of positions per frame")
    problems = [make_problem(p, bending_stiffness_Nmm2,
                             None if known_positions_mm is None else known_positions_mm[i],
                             **settings) for i, p in enumerate(frames)]
    try:
        return recording_noise(problems).to_request()
    except ValueError as exc:
        raise InputError("frames", str(exc)) from None
