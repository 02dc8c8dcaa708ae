"""Plain inputs of a stiffness calibration (no HTTP, no pydantic) and their checks.

A calibration is a set of frames of one wire, each a measured centerline (mm, tip first
unless ``order`` says otherwise) with the loads that bend it known: each load an arclength
``s_mm`` from the distal tip and a force vector ``force_mN`` (mN) in the frame of the points,
what the surroundings exert on the wire (a hanging mass ``m`` is ``m g`` along gravity; a
load cell's reading is its force on the wire). Every check raises
:class:`rodforce.errors.InputError` naming the field as the request spells it
(``frames[2].loads[0].s_mm``), so the library and the HTTP 422 say the same words.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from rodforce.errors import InputError
from rodforce.solver import checks
from rodforce.solver.problem import Anchor, Smoothing

ProfileKind = Literal["constant", "soft_tip", "table"]
PROFILE_KINDS = ("constant", "soft_tip", "table")
MAX_LOADS_PER_FRAME = 6
"""Loads a frame may carry (a bench rarely applies more than two at once)."""
MAX_LOAD_MN = 1e5
"""100 N: far beyond any load a guidewire bench applies (a unit mix-up)."""
MAX_GRID_NODES = 200
"""Nodes of a ``table`` profile (its normal equations are dense, P × P)."""
CLAMP_MARGIN_MM = 2.0
"""A load this close to the base end of the centerline (the clamp) bends nothing imaged."""


@dataclass(frozen=True)
class Load:
    """A known load on a calibration frame.

    Attributes
    ----------
    s_mm : float
        Arclength from the distal tip where it acts (mm).
    force_mN : ndarray, shape (d,)
        The force the surroundings exert on the wire (mN), in the frame of the points.
    """

    s_mm: float
    force_mN: np.ndarray


@dataclass(frozen=True)
class CalibrationFrame:
    """One frame: its centerline (n, d) mm and the loads (none: an unloaded frame)."""

    points_mm: np.ndarray
    loads: tuple[Load, ...] = ()
    order: Literal["tip_to_base", "base_to_tip", "auto"] = "tip_to_base"
    id: str | int | None = None


@dataclass(frozen=True)
class ProfileSpec:
    """The shape of ``EI(s)`` to find.

    Attributes
    ----------
    kind : {"constant", "soft_tip", "table"}
    grid_mm : tuple of float, optional
        ``table``: the nodes (mm from the tip, increasing); default every 10 mm.
    transition_mm : float
        ``soft_tip``: length over which the compliance blends from the tip's to the body's
        (0: a sharp step).
    tip_length_range_mm : (lo, hi), optional
        ``soft_tip``: where to search the tip length (default 1 mm to 10 mm short of the
        shortest frame).
    smoothness : float, optional
        ``table``: weight of the smoothness penalty relative to the data's (None: chosen
        by an information criterion, :func:`.profiles._choose_lambda`).
    """

    kind: ProfileKind = "constant"
    grid_mm: tuple[float, ...] | None = None
    transition_mm: float = 0.0
    tip_length_range_mm: tuple[float, float] | None = None
    smoothness: float | None = None


@dataclass(frozen=True)
class CalibrationProblem:
    """Everything :func:`rodforce.solver.calibrate.calibrate` needs.

    ``anchor`` is how the proximal end is held, as for estimation: ``free`` (default)
    fits each frame's base position and tangent, ``known`` takes the clamp's pose (one
    clamp for every frame).
    """

    frames: tuple[CalibrationFrame, ...]
    profile: ProfileSpec = field(default_factory=ProfileSpec)
    anchor: Anchor = field(default_factory=Anchor)
    smoothing: Smoothing = field(default_factory=Smoothing)
    relinearize_iterations: int = 30

    def validate(self) -> None:
        """Check every number; raise :class:`InputError` naming the field."""
        if len(self.frames) == 0:
            raise InputError("frames", "need at least one frame with a known load")
        dim = None
        for i, fr in enumerate(self.frames):
            pre = f"frames[{i}]"
            checks.check_points_mm(fr.points_mm, f"{pre}.centerline.points")
            d = int(np.shape(fr.points_mm)[1])
            if dim is None:
                dim = d
            elif d != dim:
                raise InputError(f"{pre}.centerline.points", f"has {d} coordinates per point, "
                                 f"frames[0] has {dim}: every frame must be 2D or every 3D")
            if fr.order not in ("tip_to_base", "base_to_tip", "auto"):
                raise InputError(f"{pre}.centerline.order", "must be tip_to_base, base_to_tip "
                                 f"or auto, got {fr.order!r}")
            if len(fr.loads) > MAX_LOADS_PER_FRAME:
                raise InputError(f"{pre}.loads", f"at most {MAX_LOADS_PER_FRAME} loads per "
                                 f"frame, got {len(fr.loads)}")
            for k, ld in enumerate(fr.loads):
                check_load(ld, d, f"{pre}.loads[{k}]")
        if not any(fr.loads for fr in self.frames):
            raise InputError("frames", "no frame has a load: the stiffness shows only in how "
                             "a known load bends the wire")
        a = self.anchor
        if a.at not in ("base", "tip"):
            raise InputError("anchor.at", f"must be 'base' or 'tip', got {a.at!r}")
        try:
            checks.check_anchor(a.mode, a.position_mm, a.tangent, dim)
        except InputError as exc:
            raise InputError(exc.field, exc.problem) from None
        check_profile(self.profile)


def check_load(load: Load, dim: int, field: str) -> None:
    """A load's arclength is a finite number >= 0 and its force has ``dim`` finite
    components below :data:`MAX_LOAD_MN` (the position against the wire's length is
    checked once the centerline is prepared, :func:`check_on_wire`)."""
    s = load.s_mm
    if not (isinstance(s, (int, float, np.floating)) and np.isfinite(s)):
        raise InputError(f"{field}.s_mm", f"must be a finite number, got {s!r}")
    if s < 0:
        raise InputError(f"{field}.s_mm", f"must be >= 0 (mm from the tip), got {s:g}: the "
                         "load is off the wire")
    f = np.asarray(load.force_mN, dtype=float)
    if f.ndim != 1 or len(f) != dim:
        raise InputError(f"{field}.force_mN", f"must have {dim} components, as the "
                         f"frame's points have, got {f.size}")
    if not np.all(np.isfinite(f)):
        raise InputError(f"{field}.force_mN", "components must be finite numbers (mN)")
    if float(np.linalg.norm(f)) > MAX_LOAD_MN:
        raise InputError(f"{field}.force_mN", f"|force| {np.linalg.norm(f):.3g} mN is above "
                         f"{MAX_LOAD_MN:g} mN: is it in mN (1 N = 1000 mN)?")


def check_on_wire(s_mm: float, length_mm: float, field: str) -> None:
    """A load acts on the imaged wire, distal to the clamp: ``0 <= s <= L − margin``."""
    if s_mm > length_mm:
        raise InputError(field, f"{s_mm:g} mm is off the wire: the centerline is "
                         f"{length_mm:.1f} mm long from the tip")
    if s_mm > length_mm - CLAMP_MARGIN_MM:
        raise InputError(field, f"{s_mm:g} mm is at the clamp (within {CLAMP_MARGIN_MM:g} mm "
                         f"of the base end, {length_mm:.1f} mm from the tip): a load there "
                         "bends nothing that is imaged; apply it distal to the clamp")


def check_profile(p: ProfileSpec) -> None:
    if p.kind not in PROFILE_KINDS:
        raise InputError("profile.kind", f"must be one of {', '.join(PROFILE_KINDS)}, got "
                         f"{p.kind!r}")
    if p.grid_mm is not None:
        if p.kind != "table":
            raise InputError("profile.grid_mm", f"is only used with kind 'table', not "
                             f"{p.kind!r}")
        g = np.asarray(p.grid_mm, dtype=float)
        if g.ndim != 1 or len(g) < 2:
            raise InputError("profile.grid_mm", "needs at least 2 nodes (mm from the tip)")
        if len(g) > MAX_GRID_NODES:
            raise InputError("profile.grid_mm", f"at most {MAX_GRID_NODES} nodes, got {len(g)}")
        if not np.all(np.isfinite(g)) or g[0] < 0 or np.any(np.diff(g) <= 0):
            raise InputError("profile.grid_mm", "must be finite, >= 0 and strictly "
                             "increasing (mm from the tip)")
    if not (np.isfinite(p.transition_mm) and 0 <= p.transition_mm <= 100):
        raise InputError("profile.transition_mm", f"must be 0 to 100 mm, got {p.transition_mm}")
    if p.transition_mm and p.kind != "soft_tip":
        raise InputError("profile.transition_mm", "is only used with kind 'soft_tip'")
    if p.tip_length_range_mm is not None:
        if p.kind != "soft_tip":
            raise InputError("profile.tip_length_range_mm", "is only used with kind 'soft_tip'")
        r = np.asarray(p.tip_length_range_mm, dtype=float)
        if r.shape != (2,) or not np.all(np.isfinite(r)) or not 0 < r[0] < r[1]:
            raise InputError("profile.tip_length_range_mm", "must be [lo, hi] mm with "
                             "0 < lo < hi")
    if p.smoothness is not None:
        if p.kind != "table":
            raise InputError("profile.smoothness", "is only used with kind 'table'")
        if not (np.isfinite(p.smoothness) and p.smoothness >= 0):
            raise InputError("profile.smoothness", f"must be >= 0, got {p.smoothness}")
