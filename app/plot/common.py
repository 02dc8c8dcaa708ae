"""What the figures share: colours, the names of the axes and views, and the words that
describe a force.

The axes are those of the input (x, y, z mm, or the patient's L, P, S for 3D Slicer
input, :func:`frame_of_request`); a 3D frame is drawn in the coordinate plane closest to
the wire's own plane, with the side view below it (:func:`projections`), so every axis
keeps its name.
"""

from __future__ import annotations

import numpy as np

FORCE_COLOR = "tab:red"
TRUTH_COLOR = "tab:green"
# Longest arrow as a fraction of the drawing's span, and the shortest one drawn (a
# 8 mN force next to a 500 mN one would otherwise be a dot).
ARROW_FRACTION = 0.22
MIN_ARROW_FRACTION = 0.035

AXIS_NAMES = {
    "xyz": ("x (mm)", "y (mm)", "z (mm)"),
    # 3D Slicer and DICOM's patient frame: the service answers Slicer input in LPS mm.
    "LPS": ("L: x, to the patient's left (mm)", "P: y, posterior (mm)",
            "S: z, superior (mm)"),
}
# The view looking along one axis, in words (LPS: the usual radiological names).
VIEW_NAMES = {
    "xyz": ("view along x", "view along y", "view along z"),
    "LPS": ("lateral view (along L)", "frontal view (along P)", "axial view (along S)"),
}


def frame_of_request(request: dict) -> str:
    """The frame the reply to ``request`` is in: ``"LPS"`` when its centerline is a 3D
    Slicer markups document (the service converts it to LPS mm), else ``"xyz"``."""
    centerline = request.get("centerline") if isinstance(request, dict) else None
    if isinstance(centerline, dict) and centerline.get("slicer_markups") is not None:
        return "LPS"
    return "xyz"


def projections(points: np.ndarray, frame: str = "xyz") -> list[tuple[np.ndarray, str, str,
                                                                          str]]:
    """Views as (P (d, 2), x label, y label, view name): the two axes of a 2D input; for
    3D, the coordinate plane whose normal is closest to the wire's plane normal (the
    smallest principal direction), longer axis horizontal, and the side view with the
    third axis vertical. Coordinate planes, not principal axes, so the axes keep the
    input's names."""
    names = AXIS_NAMES.get(frame, AXIS_NAMES["xyz"])
    if points.shape[1] == 2:
        return [(np.eye(2), names[0], names[1], "")]
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    k = int(np.argmax(np.abs(vt[2])))  # the coordinate axis closest to the plane normal
    i, j = sorted((a for a in range(3) if a != k), key=lambda a: -np.ptp(points[:, a]))
    eye = np.eye(3)
    views = VIEW_NAMES.get(frame, VIEW_NAMES["xyz"])
    return [(eye[:, [i, j]], names[i], names[j], views[k]),
            (eye[:, [i, k]], names[i], names[k], views[j])]


def arclength(points: np.ndarray) -> np.ndarray:
    """Cumulative chord length (n,) of ``points`` (n, d), from 0 at the first point (mm)."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def magnitude_interval(force) -> str:
    """A force's 95 % interval of the magnitude as the table shows it (mN): ``lo–hi``, or
    ``± half-width`` when the reply has no range."""
    if force.ci95_range_mN is not None:
        lo, hi = force.ci95_range_mN
        return f"{lo:.1f}–{hi:.1f}"
    return f"± {force.ci95_mN:.1f}"


def force_label(force, k: int) -> str:
    """A force's full description: magnitude (mN) and its 95 % interval, position s
    (mm from the tip) and its 95 % interval when estimated."""
    if force.ci95_range_mN is not None:
        lo, hi = force.ci95_range_mN
        ci = f"95 %: {lo:.1f}–{hi:.1f} mN"
    else:
        ci = f"± {force.ci95_mN:.1f} mN (95 %)"
    where = f"s = {force.s_mm:.1f} mm"
    if force.s_ci95_range_mm is not None:
        lo, hi = force.s_ci95_range_mm
        where += f" (95 %: {lo:.1f}–{hi:.1f})"
    return f"F{k + 1}: {force.magnitude_mN:.1f} mN\n{ci}\n{where}"


def force_tag(force, k: int) -> str:
    """The short tag drawn at an arrow (the table below the drawing has the rest)."""
    return f"F{k + 1} {force.magnitude_mN:.1f} mN"
