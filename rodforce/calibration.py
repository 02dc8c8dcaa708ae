"""The library's stiffness calibration: :func:`calibrate` on plain dicts and arrays.

The same body as ``POST /v1/calibrate`` in Python: frames as dicts ``{"points_mm",
"loads": [{"s_mm", "force_mN"}]}`` (optionally ``"order"``, ``"id"``), the profile and the
anchor as the request's keys. Bad input raises :class:`rodforce.errors.InputError` naming
the field as the request spells it (``frames[1].loads[0].force_mN``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from rodforce.errors import InputError
from rodforce.solver.calibrate import (
    Calibration,
    CalibrationFrame,
    CalibrationProblem,
    Load,
    ProfileSpec,
)
from rodforce.solver.calibrate import calibrate as _calibrate
from rodforce.solver.problem import Anchor, Smoothing

FRAME_KEYS = {"points_mm", "loads", "order", "id"}
LOAD_KEYS = {"s_mm", "force_mN"}
PROFILE_KEYS = {"kind", "grid_mm", "transition_mm", "tip_length_range_mm", "smoothness"}
ANCHOR_KEYS = {"mode", "at", "position_mm", "tangent"}
SMOOTHING_KEYS = {"method", "window_mm", "polyorder"}


def _mapping(value: Any, field: str, keys: set[str]) -> Mapping:
    if not isinstance(value, Mapping):
        raise InputError(field, f"must be a dict, got {type(value).__name__}")
    unknown = sorted(set(value) - keys)
    if unknown:
        raise InputError(f"{field}.{unknown[0]}" if field else unknown[0],
                         f"unknown key (one of {', '.join(sorted(keys))})")
    return value


def _array(value: Any, field: str, ndim: int) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(field, "must be numbers") from None
    if a.ndim != ndim:
        raise InputError(field, "must be a list of numbers" if ndim == 1 else
                         "must be an (n, 2) or (n, 3) array of numbers (mm)")
    return a


def _frame(raw: Any, i: int) -> CalibrationFrame:
    pre = f"frames[{i}]"
    fr = _mapping(raw, pre, FRAME_KEYS)
    if "points_mm" not in fr:
        raise InputError(f"{pre}.points_mm", "is required: the centerline (n, d) in mm")
    points = _array(fr["points_mm"], f"{pre}.centerline.points", 2)
    loads_raw = fr.get("loads", [])
    if isinstance(loads_raw, (str, bytes, Mapping)) or not isinstance(loads_raw, Sequence):
        raise InputError(f"{pre}.loads", "must be a list of {'s_mm', 'force_mN'}")
    loads = []
    for k, ld in enumerate(loads_raw):
        f = f"{pre}.loads[{k}]"
        ld = _mapping(ld, f, LOAD_KEYS)
        for key in LOAD_KEYS:
            if key not in ld:
                raise InputError(f"{f}.{key}", "is required")
        try:
            s = float(ld["s_mm"])
        except (TypeError, ValueError):
            raise InputError(f"{f}.s_mm", "must be a number (mm from the tip)") from None
        loads.append(Load(s, _array(ld["force_mN"], f"{f}.force_mN", 1)))
    return CalibrationFrame(points, tuple(loads), fr.get("order", "tip_to_base"), fr.get("id"))


def profile_spec(profile: str | Mapping | ProfileSpec, grid_mm: Sequence[float] | None = None
                 ) -> ProfileSpec:
    """The :class:`ProfileSpec` of ``profile`` (a kind, or a dict with the request's keys)."""
    if isinstance(profile, ProfileSpec):
        spec = profile
    elif isinstance(profile, str):
        spec = ProfileSpec(kind=profile)
    else:
        p = dict(_mapping(profile, "profile", PROFILE_KEYS))
        for key in ("grid_mm", "tip_length_range_mm"):
            if p.get(key) is not None:
                p[key] = tuple(float(v) for v in _array(p[key], f"profile.{key}", 1))
        spec = ProfileSpec(**p)
    if grid_mm is not None:
        grid = tuple(float(v) for v in _array(grid_mm, "profile.grid_mm", 1))
        spec = ProfileSpec(spec.kind, grid, spec.transition_mm, spec.tip_length_range_mm,
                           spec.smoothness)
    return spec


def make_calibration_problem(frames: Sequence[Mapping], profile="constant",
                             anchor: Mapping | None = None,
                             grid_mm: Sequence[float] | None = None,
                             smoothing: Mapping | None = None) -> CalibrationProblem:
    """The :class:`CalibrationProblem` that :func:`calibrate` solves."""
    if isinstance(frames, (str, bytes, Mapping)) or not isinstance(frames, Sequence):
        raise InputError("frames", "must be a list of frames {'points_mm', 'loads'}")
    anc = Anchor()
    if anchor is not None:
        a = dict(_mapping(anchor, "anchor", ANCHOR_KEYS))
        for key in ("position_mm", "tangent"):
            if a.get(key) is not None:
                a[key] = _array(a[key], f"anchor.{key}", 1)
        anc = Anchor(**a)
    sm = Smoothing() if smoothing is None else Smoothing(
        **_mapping(smoothing, "smoothing", SMOOTHING_KEYS))
    return CalibrationProblem(tuple(_frame(f, i) for i, f in enumerate(frames)),
                              profile_spec(profile, grid_mm), anc, sm)


def calibrate(frames: Sequence[Mapping], profile: str | Mapping = "constant",
              anchor: Mapping | None = None, grid_mm: Sequence[float] | None = None,
              smoothing: Mapping | None = None) -> Calibration:
    """Find a wire's bending stiffness profile ``EI(s)`` from frames with known loads.

    Parameters
    ----------
    frames : sequence of dict
        Each ``{"points_mm": (n, d) mm tip first, "loads": [{"s_mm": mm from the tip,
        "force_mN": (d,) mN in the points' frame}]}``, optionally ``"order"``
        (``"tip_to_base"``, ``"base_to_tip"``, ``"auto"``) and ``"id"``. ``force_mN`` is
        what the surroundings exert on the wire: a hanging mass ``m`` (g) is
        ``m · 9.81`` mN along gravity, a load cell's reading its force on the wire.
    profile : {"constant", "soft_tip", "table"} or dict
        Or ``{"kind", "grid_mm", "transition_mm", "tip_length_range_mm", "smoothness"}``.
    anchor : dict, optional
        As in a request (``{"mode": "known", "at": "base", "position_mm", "tangent"}``);
        default ``free``.
    grid_mm : sequence of float, optional
        ``table``: the nodes (mm from the tip).
    smoothing : dict, optional
        As in a request.

    Returns
    -------
    Calibration
        ``.profile`` (``bending_stiffness_Nmm2`` (m, 2), ``ci95_Nmm2`` (m, 3) with NaN
        where the data cannot bound EI, ``tip_length_mm``...), ``.fit``, ``.warnings``;
        ``.to_dict()`` is the reply of ``POST /v1/calibrate``.

    Raises
    ------
    rodforce.errors.InputError
        Bad input; ``.field`` names it (``frames[0].loads[1].s_mm``).
    """
    return _calibrate(make_calibration_problem(frames, profile, anchor, grid_mm, smoothing))
