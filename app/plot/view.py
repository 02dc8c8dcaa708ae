"""The view of the wire in a frame's figure: one arrow per force pointing at the contact
(the push of the surroundings on the instrument), its length proportional to the
magnitude and tagged ``F1 70.8 mN``, and the stretch of the shape inside each estimated
position's 95 % interval."""

from __future__ import annotations

import numpy as np

from rodforce.app.plot.common import arclength, force_tag
from rodforce.solver.problem import Result


def arrow_geometry(P, forces, scale, min_len) -> list[tuple[np.ndarray, np.ndarray]]:
    """(head, tail) per force in the view ``P``: the head is at the contact."""
    out = []
    for force in forces:
        vec = np.asarray(force["force_mN"], float)
        mag = float(np.linalg.norm(vec))
        length = max(mag * scale, min_len)  # length of the full (unprojected) arrow
        head = np.asarray(force["position_mm"], float) @ P
        out.append((head, head - (vec / max(mag, 1e-12)) * length @ P))
    return out


def _label_anchor(head, tail, min_len) -> tuple[np.ndarray, str, str]:
    """Label position just beyond the tail, along the arrow (never on the shaft)."""
    v = head - tail
    nv = float(np.linalg.norm(v))
    off = -v / nv * min_len * 0.6 if nv > 1e-9 else np.zeros(2)
    ha = "right" if off[0] < -1e-9 else "left" if off[0] > 1e-9 else "center"
    va = "top" if off[1] < -1e-9 else "bottom" if off[1] > 1e-9 else "center"
    return tail + off, ha, va


def draw_arrows(ax, geometry, forces, min_len, color, labels: bool, style="-"):
    """Draw one arrow per force (``geometry`` from :func:`arrow_geometry`) with a dot at
    the contact; with ``labels``, its tag beyond the tail. Returns the tags' texts (for
    :mod:`rodforce.app.plot.layout` to move apart)."""
    texts = []
    for k, ((head, tail), force) in enumerate(zip(geometry, forces, strict=True)):
        ax.annotate("", xy=head, xytext=tail, annotation_clip=False,
                    arrowprops={"arrowstyle": "-|>", "color": color, "lw": 2, "ls": style,
                                "shrinkA": 0, "shrinkB": 0})
        ax.plot(*head, "o", ms=4, color=color, zorder=4)
        if labels:
            pos, ha, va = _label_anchor(head, tail, min_len)
            texts.append(ax.text(*pos, force_tag(force["obj"], k), color=color,
                                 fontsize=7.5, ha=ha, va=va, zorder=5,
                                 bbox={"boxstyle": "round,pad=0.2", "fc": "white",
                                       "ec": color, "alpha": 0.85, "lw": 0.6}))
    return texts


def view_extent(m, geometries, min_len) -> np.ndarray:
    """Points (k, 2) the view must contain: the curve, arrow ends and label anchors."""
    pts = [m]
    for geom in geometries:
        for head, tail in geom:
            pts.append(np.vstack([head, tail, _label_anchor(head, tail, min_len)[0]]))
    return np.vstack(pts)


def interval_segments(result: Result, curve: np.ndarray) -> list[np.ndarray]:
    """The stretch of ``curve`` (n, d) inside each force's 95 % interval of s, (m, d) each,
    for the forces whose positions were estimated."""
    s = (np.asarray(result.s_nodes_mm, float)
         if result.s_nodes_mm is not None and len(result.s_nodes_mm) == len(curve)
         else arclength(curve))
    out = []
    for force in result.forces:
        if force.s_ci95_range_mm is None:
            continue
        lo, hi = force.s_ci95_range_mm
        grid = np.linspace(lo, hi, max(2, int(np.ceil((hi - lo) / 0.5)) + 1))
        out.append(np.stack([np.interp(grid, s, curve[:, j]) for j in range(curve.shape[1])],
                            1))
    return out


def forces_as_dicts(result: Result) -> list[dict]:
    """The estimated forces as :func:`arrow_geometry` takes them (``obj``: the force)."""
    return [{"force_mN": f.force_mN, "position_mm": f.position_mm, "obj": f}
            for f in result.forces]


def truth_as_dicts(truth: dict | None) -> list[dict]:
    """The true forces of ``truth`` (``forces_mN``, ``positions_mm``) as
    :func:`arrow_geometry` takes them; none without a truth."""
    if not truth:
        return []
    return [{"force_mN": f, "position_mm": p, "obj": None}
            for f, p in zip(truth["forces_mN"], truth["positions_mm"], strict=True)]
