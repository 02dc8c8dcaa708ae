"""``rodforce plot``: draw one frame's estimate, or a sequence's tracks, as a PNG
(matplotlib Agg, no display).

A frame (:func:`plot_frame`) is drawn from the top down as:

- a title in words: how many contact forces, the largest, how well the model fits;
- the view of the wire: the measured centerline, the model's fitted shape, tip and
  base, one arrow per force pointing at the contact (it is the push of the surroundings
  on the instrument), its length proportional to the magnitude and tagged ``F1 70.8 mN``,
  and each estimated position's 95 % interval as a band along the shape. The axes are
  those of the input (x, y, z mm, or the patient's L, P, S for 3D Slicer input) at equal
  scale; a 3D frame is drawn in the coordinate plane closest to the wire's own plane,
  with the side view (the remaining axis) below it, so every axis keeps its name;
- the fit residual along s: 0.1 mm of misfit is invisible on a 200 mm shape, and a
  systematic bump there is what a missed or misplaced force leaves;
- the key, a table of the forces (magnitude and its 95 % interval in mN, position s from
  the tip and its 95 % interval in mm) and, at the bottom, how it was computed and every
  warning of the reply, in full.

Labels are placed so that no two texts overlap (tests/app/test_plot.py checks every text
box of the figure).

A sequence (:func:`plot_sequence`, the reply of ``/v1/estimate/sequence`` or
``rodforce track``) is drawn as two panels over time: each track's force magnitude and
its position s, each with its 95 % interval as a band, one colour per track id from the
Okabe–Ito palette (colour-blind safe); frames that could not be solved are marked.
"""

from __future__ import annotations

import textwrap

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rodforce.solver.problem import Problem, Result  # noqa: E402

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
FOOTER_WIDTH_CHARS = 150  # wrap of the warnings at 7 pt on the 8.5 in wide figure
STATUS_WORDS = {
    "time_limit": "the solver stopped at its time limit: the answer may not be the best",
    "inaccurate": "the solver reports its answer as inaccurate",
}


def frame_of_request(request: dict) -> str:
    """The frame the reply to ``request`` is in: ``"LPS"`` when its centerline is a 3D
    Slicer markups document (the service converts it to LPS mm), else ``"xyz"``."""
    centerline = request.get("centerline") if isinstance(request, dict) else None
    if isinstance(centerline, dict) and centerline.get("slicer_markups") is not None:
        return "LPS"
    return "xyz"


def _projections(points: np.ndarray, frame: str = "xyz") -> list[tuple[np.ndarray, str, str,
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


def _arclength(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def _residual(points: np.ndarray, fitted: np.ndarray) -> tuple[np.ndarray, str]:
    """Residual per measured point, (n,), and its description.

    2D: signed component normal to the fitted curve (mm), so a bend the model misses
    shows as a bump of one sign; 3D: distance (mm).
    """
    if fitted.shape != points.shape:
        # different sampling: distance to the nearest fitted point
        d = np.linalg.norm(points[:, None, :] - fitted[None, :, :], axis=2)
        return d.min(axis=1), "distance to fitted shape (mm)"
    diff = points - fitted
    if points.shape[1] == 3:
        return np.linalg.norm(diff, axis=1), "|measured − fitted| (mm)"
    t = np.gradient(fitted, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    return -t[:, 1] * diff[:, 0] + t[:, 0] * diff[:, 1], "normal residual (mm)"


def _moving_average(v: np.ndarray, s: np.ndarray, window_mm: float = 5.0) -> np.ndarray:
    step = float(np.median(np.diff(s))) if len(s) > 1 else 1.0
    k = max(1, int(round(window_mm / max(step, 1e-9))))
    kernel = np.ones(k) / k
    pad = np.pad(v, (k // 2, k - 1 - k // 2), mode="edge")
    return np.convolve(pad, kernel, mode="valid")


def _magnitude_interval(force) -> str:
    if force.ci95_range_mN is not None:
        lo, hi = force.ci95_range_mN
        return f"{lo:.1f}–{hi:.1f}"
    return f"± {force.ci95_mN:.1f}"


def _label(force, k: int) -> str:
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


def _tag(force, k: int) -> str:
    """The short tag drawn at an arrow (the table below the drawing has the rest)."""
    return f"F{k + 1} {force.magnitude_mN:.1f} mN"


def _overlap(a, b, pad: float = 1.0) -> bool:
    return a.x0 < b.x1 + pad and b.x0 < a.x1 + pad and a.y0 < b.y1 + pad and b.y0 < a.y1 + pad


def _declutter(ax, texts) -> None:
    """Move labels apart (vertically, in display space) until their boxes do not overlap."""
    renderer = ax.figure.canvas.get_renderer()
    placed = []
    for txt in texts:
        for _ in range(30):
            box = txt.get_window_extent(renderer)
            hit = next((b for b in placed if _overlap(box, b, 2.0)), None)
            if hit is None:
                break
            dy = hit.y0 - box.y1 - 3 if box.y0 < hit.y0 else hit.y1 - box.y0 + 3
            x, y = ax.transData.transform(txt.get_position())
            txt.set_position(ax.transData.inverted().transform((x, y + dy)))
        placed.append(txt.get_window_extent(renderer))


def _fit_texts(fig, views: list[tuple], passes: int = 4) -> None:
    """Grow the views' limits until every label box lies inside its axes, keeping the
    views' common x range (a few passes: zooming out shrinks the data under a label of
    fixed size in points). ``views``: (axes, texts) pairs. Expects a drawn figure and
    leaves it drawn."""
    for _ in range(passes):
        renderer = fig.canvas.get_renderer()
        grown = False
        for ax, texts in views:
            inside = ax.get_window_extent(renderer).padded(-4)
            boxes = [t.get_window_extent(renderer).padded(4) for t in texts]
            if all(inside.x0 <= b.x0 and b.x1 <= inside.x1 and inside.y0 <= b.y0
                   and b.y1 <= inside.y1 for b in boxes):
                continue
            inv = ax.transData.inverted()
            corners = np.array([inv.transform((b.x0, b.y0)) for b in boxes]
                               + [inv.transform((b.x1, b.y1)) for b in boxes])
            x0, x1 = ax.get_xlim()
            y0, y1 = ax.get_ylim()
            ax.set_ylim(min(y0, corners[:, 1].min()), max(y1, corners[:, 1].max()))
            xlim = (min(x0, corners[:, 0].min()), max(x1, corners[:, 0].max()))
            for other, _ in views:  # the views share the horizontal axis
                other.set_xlim(min(xlim[0], other.get_xlim()[0]),
                               max(xlim[1], other.get_xlim()[1]))
            grown = True
        if not grown:
            return
        fig.canvas.draw()


def _hide_colliding_ticks(fig) -> None:
    """Hide an x tick label that collides with a y tick label of the same axes (at the
    lower left corner, where both axes may put a tick). Expects a drawn figure."""
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        ys = [t.get_window_extent(renderer) for t in ax.get_yticklabels()
              if t.get_visible() and t.get_text()]
        for t in ax.get_xticklabels():
            if t.get_visible() and t.get_text() and any(
                    _overlap(t.get_window_extent(renderer), b) for b in ys):
                t.set_visible(False)


def _arrow_geometry(P, forces, scale, min_len) -> list[tuple[np.ndarray, np.ndarray]]:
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


def _draw_arrows(ax, geometry, forces, min_len, color, labels: bool, style="-"):
    texts = []
    for k, ((head, tail), force) in enumerate(zip(geometry, forces, strict=True)):
        ax.annotate("", xy=head, xytext=tail, annotation_clip=False,
                    arrowprops={"arrowstyle": "-|>", "color": color, "lw": 2, "ls": style,
                                "shrinkA": 0, "shrinkB": 0})
        ax.plot(*head, "o", ms=4, color=color, zorder=4)
        if labels:
            pos, ha, va = _label_anchor(head, tail, min_len)
            texts.append(ax.text(*pos, _tag(force["obj"], k), color=color,
                                 fontsize=7.5, ha=ha, va=va, zorder=5,
                                 bbox={"boxstyle": "round,pad=0.2", "fc": "white",
                                       "ec": color, "alpha": 0.85, "lw": 0.6}))
    return texts


def _view_extent(m, geometries, min_len) -> np.ndarray:
    """Points (k, 2) the view must contain: the curve, arrow ends and label anchors."""
    pts = [m]
    for geom in geometries:
        for head, tail in geom:
            pts.append(np.vstack([head, tail, _label_anchor(head, tail, min_len)[0]]))
    return np.vstack(pts)


def _interval_segments(result: Result, curve: np.ndarray) -> list[np.ndarray]:
    """The stretch of ``curve`` (n, d) inside each force's 95 % interval of s, (m, d) each,
    for the forces whose positions were estimated."""
    s = (np.asarray(result.s_nodes_mm, float)
         if result.s_nodes_mm is not None and len(result.s_nodes_mm) == len(curve)
         else _arclength(curve))
    out = []
    for force in result.forces:
        if force.s_ci95_range_mm is None:
            continue
        lo, hi = force.s_ci95_range_mm
        grid = np.linspace(lo, hi, max(2, int(np.ceil((hi - lo) / 0.5)) + 1))
        out.append(np.stack([np.interp(grid, s, curve[:, j]) for j in range(curve.shape[1])],
                            1))
    return out


def _forces_as_dicts(result: Result) -> list[dict]:
    return [{"force_mN": f.force_mN, "position_mm": f.position_mm, "obj": f}
            for f in result.forces]


def _truth_as_dicts(truth: dict | None) -> list[dict]:
    if not truth:
        return []
    return [{"force_mN": f, "position_mm": p, "obj": None}
            for f, p in zip(truth["forces_mN"], truth["positions_mm"], strict=True)]


def frame_title(result: Result) -> str:
    """The figure's title in words: what was found and how well the model fits (how it
    was computed is in the footer)."""
    n = len(result.forces)
    if n:
        top = max(result.forces, key=lambda f: f.magnitude_mN)
        found = (f"{n} contact force{'s' * (n != 1)} on the instrument, the largest "
                 f"{top.magnitude_mN:.1f} mN at {top.s_mm:.1f} mm from the tip")
    else:
        found = "No contact force found on the instrument"
    given = all(f.s_ci95_range_mm is None for f in result.forces) and result.method == "known"
    where = "positions given" if given else "positions estimated"
    line2 = f"{where}; the model fits the centerline to {result.rms_residual_mm:.2f} mm rms"
    if result.status != "optimal":
        line2 += "; " + STATUS_WORDS.get(result.status, f"solver status: {result.status}")
    return f"{found}\n{line2}"


def frame_footer(result: Result) -> list[str]:
    """The footer's lines: how the answer was computed, then every warning, wrapped."""
    lines = [f"Computed by method {result.method} (solver {result.backend}, {result.status}) "
             f"in {result.time_ms:.0f} ms."]
    if result.warnings:
        lines.append(f"Warnings ({len(result.warnings)}):")
        for w in result.warnings:
            lines += textwrap.wrap(w, FOOTER_WIDTH_CHARS, initial_indent="• ",
                                   subsequent_indent="  ")
    else:
        lines.append("No warnings.")
    return lines


def _force_table(ax, result: Result, scale: float, min_len: float) -> None:
    """The forces as a table filling ``ax`` (axis off), with the arrow scale above it."""
    ax.axis("off")
    if not result.forces:
        ax.text(0.0, 0.5, "No contact force in this frame.", fontsize=8, va="center",
                transform=ax.transAxes)
        return
    head = ["force", "magnitude (mN)", "95 % interval (mN)", "s from the tip (mm)",
            "95 % interval of s (mm)", "normal / tangential (mN)"]
    rows = []
    for k, f in enumerate(result.forces):
        s_ci = "–" if f.s_ci95_range_mm is None else \
            f"{f.s_ci95_range_mm[0]:.1f}–{f.s_ci95_range_mm[1]:.1f}"
        rows.append([f"F{k + 1}", f"{f.magnitude_mN:.1f}", _magnitude_interval(f),
                     f"{f.s_mm:.1f}", s_ci, f"{f.normal_mN:.1f} / {f.tangential_mN:.1f}"])
    table = ax.table(cellText=rows, colLabels=head, cellLoc="center", loc="center",
                     bbox=[0.0, 0.0, 1.0, 1.0],
                     colWidths=[0.08, 0.15, 0.19, 0.17, 0.21, 0.2])
    table.auto_set_font_size(False)
    table.set_fontsize(7.5)
    for (r, c), cell in table.get_celld().items():
        cell.set_edgecolor("0.8")
        if r == 0:
            cell.set_facecolor("0.95")
        elif c == 0:
            cell.get_text().set_color(FORCE_COLOR)
    if scale > 0:
        ax.set_title(f"Arrow length: 10 mm ≙ {10.0 / scale:.0f} mN (at least {min_len:.0f} "
                     "mm). Each arrow points at its contact: the push of the surroundings "
                     "on the instrument.", fontsize=7, color="0.35", loc="left")


def plot_frame(
    problem: Problem,
    result: Result,
    path: str,
    title: str | None = None,
    truth: dict | None = None,
    frame: str = "xyz",
) -> None:
    """Write a PNG of the frame to ``path`` (see :func:`frame_figure`)."""
    fig = frame_figure(problem, result, title, truth, frame)
    fig.savefig(path)
    plt.close(fig)


def frame_figure(
    problem: Problem,
    result: Result,
    title: str | None = None,
    truth: dict | None = None,
    frame: str = "xyz",
):
    """The figure of one frame's estimate (the module docstring describes it).

    Parameters
    ----------
    problem, result : the frame's input and estimate.
    title : overrides the default title (:func:`frame_title`).
    truth : optional ground truth to draw as dashed green arrows, with keys
        ``forces_mN`` (K, d) and ``positions_mm`` (K, d) (e.g. from a simulated case).
    frame : the input's frame, naming the axes: ``"xyz"`` (x, y, z mm) or ``"LPS"`` (3D
        Slicer input; see :func:`frame_of_request`).
    """
    pts = np.asarray(problem.points_mm, float)
    views = _projections(pts, frame)
    fitted = None if result.fitted_points_mm is None else np.asarray(result.fitted_points_mm)
    forces = _forces_as_dicts(result)
    true_forces = _truth_as_dicts(truth)
    span = float(np.ptp(pts, axis=0).max()) or 1.0
    mags = [np.linalg.norm(f["force_mN"]) for f in forces + true_forces]
    max_mag = max(mags, default=0.0)
    scale = ARROW_FRACTION * span / max_mag if max_mag > 0 else 0.0
    min_len = MIN_ARROW_FRACTION * span
    geoms, extents = [], []
    for P, *_ in views:
        g = (_arrow_geometry(P, forces, scale, min_len),
             _arrow_geometry(P, true_forces, scale, min_len))
        geoms.append(g)
        extents.append(_view_extent(pts @ P, g, min_len))
    # One horizontal range for all views (a 3D side view lines up with the main view).
    x_lo = min(float(e[:, 0].min()) for e in extents)
    x_hi = max(float(e[:, 0].max()) for e in extents)
    pad = 0.06 * (x_hi - x_lo or 1.0)
    footer = frame_footer(result)
    # Panel heights follow the views' aspect (equal scale), so a long flat wire does
    # not float in an empty square; then the residual, the key, the table, the footer.
    width_in = 8.5
    heights = []
    for e in extents:
        h = float(np.ptp(e[:, 1])) + 2 * pad
        heights.append(float(np.clip(0.8 * width_in * h / (x_hi - x_lo + 2 * pad), 1.4, 7.0)))
    n_views = len(heights)
    if fitted is not None:
        heights.append(2.2)
    n_key = len(set(_key_labels(result, fitted is not None, bool(true_forces))))
    heights += [0.2 + 0.17 * -(-n_key // 3),
                0.35 + 0.22 * (len(result.forces) + 1) if result.forces else 0.3,
                0.13 * len(footer) + 0.05]
    fig = plt.figure(figsize=(width_in, 0.9 + 0.25 * len(heights) + sum(heights)), dpi=120,
                     layout="constrained")
    fig.get_layout_engine().set(h_pad=0.04, hspace=0.02)
    axes = fig.subplots(len(heights), 1, gridspec_kw={"height_ratios": heights},
                        squeeze=False)[:, 0]
    ax_key, ax_table, ax_foot = axes[-3:]
    clutter = []
    for ax, (P, xl, yl, view), (g_est, g_true), ext in zip(axes, views, geoms, extents,
                                                           strict=False):
        m = pts @ P
        ax.plot(m[:, 0], m[:, 1], ".", ms=2, color="0.6", label="measured centerline",
                zorder=1)
        if fitted is not None:
            f = fitted @ P
            ax.plot(f[:, 0], f[:, 1], "-", lw=1.3, color="tab:blue", label="fitted shape",
                    zorder=2)
        ax.plot(*m[0], "o", color="k", ms=5, label="tip (s = 0)", zorder=3)
        ax.plot(*m[-1], "s", color="k", ms=4, mfc="white", label="base", zorder=3)
        for k, seg in enumerate(_interval_segments(result, fitted if fitted is not None
                                                   else pts)):
            ax.plot(*(seg @ P).T, "-", lw=6, color=FORCE_COLOR, alpha=0.25,
                    solid_capstyle="butt", zorder=2,
                    label="95 % interval of the position" if k == 0 else None)
        _draw_arrows(ax, g_true, true_forces, min_len, TRUTH_COLOR, False, "--")
        texts = _draw_arrows(ax, g_est, forces, min_len, FORCE_COLOR, True)
        ax.set_xlim(x_lo - pad, x_hi + pad)
        ax.set_ylim(float(ext[:, 1].min()) - pad, float(ext[:, 1].max()) + pad)
        # Equal scale; the axes box (not the limits) gives way, so nothing is cut off.
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(xl, fontsize=8)
        ax.set_ylabel(yl, fontsize=8)
        if view:
            ax.set_title(view, fontsize=8, loc="left", color="0.3")
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
        clutter.append((ax, texts))
    if fitted is not None:
        _residual_panel(axes[n_views], pts, fitted, result)
    handles, labels = [], []
    for ax in axes[: n_views + (fitted is not None)]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if forces:
        handles.append(plt.Line2D([], [], color=FORCE_COLOR, lw=2))
        labels.append("estimated force (arrow length ∝ magnitude)")
    if true_forces:
        handles.append(plt.Line2D([], [], color=TRUTH_COLOR, lw=2, ls="--"))
        labels.append("true force")
    ax_key.axis("off")
    ax_key.legend(handles, labels, loc="center", fontsize=7.5, ncol=3, frameon=False,
                  handlelength=1.5, columnspacing=1.5)
    _force_table(ax_table, result, scale, min_len)
    ax_foot.axis("off")
    ax_foot.text(0.0, 1.0, "\n".join(footer), fontsize=7, color="0.3", ha="left", va="top",
                 transform=ax_foot.transAxes, linespacing=1.35)
    fig.suptitle(title or frame_title(result), fontsize=10)
    fig.canvas.draw()  # the layout, before measuring the labels
    for ax, texts in clutter:
        _declutter(ax, texts)
    _fit_texts(fig, [(ax, texts) for ax, texts in clutter if texts])
    _hide_colliding_ticks(fig)
    return fig


def _key_labels(result: Result, fitted: bool, truth: bool) -> list[str]:
    """The key's entries (to size its row before drawing)."""
    out = ["measured centerline", "tip (s = 0)", "base"]
    if fitted:
        out += ["fitted shape", "residual", "5 mm moving average", "noise"]
    if any(f.s_ci95_range_mm is not None for f in result.forces):
        out += ["95 % interval of the position", "95 % interval of s"]
    if result.forces:
        out.append("estimated force")
    if truth:
        out.append("true force")
    return out


def _residual_panel(ax, pts: np.ndarray, fitted: np.ndarray, result: Result) -> None:
    res, what = _residual(pts, fitted)
    s = (np.asarray(result.s_nodes_mm, float)
         if result.s_nodes_mm is not None and len(result.s_nodes_mm) == len(pts)
         else _arclength(pts))
    ax.plot(s, res, "-", lw=0.6, color="0.6", label=what)
    ax.plot(s, _moving_average(res, s), "-", lw=1.4, color="tab:blue",
            label="5 mm moving average")
    if result.noise_sigma_mm is not None:
        sig = float(result.noise_sigma_mm)
        if pts.shape[1] == 2:
            ax.axhspan(-sig, sig, color="tab:blue", alpha=0.08,
                       label=f"± estimated noise σ = {sig:.3f} mm")
        else:  # the rms distance of 3D noise of std σ per coordinate is σ√3
            ax.axhline(sig * np.sqrt(3), color="tab:blue", lw=0.9, ls=":",
                       label=f"σ√3, σ = {sig:.3f} mm estimated noise")
    for k, force in enumerate(result.forces):
        if force.s_ci95_range_mm is not None:
            ax.axvspan(*force.s_ci95_range_mm, color=FORCE_COLOR, alpha=0.1, lw=0,
                       label="95 % interval of s" if k == 0 else None)
        ax.axvline(force.s_mm, color=FORCE_COLOR, lw=0.9, ls="--")
    ax.set_xlim(s[0], s[-1])
    _force_marks(ax, result)
    ax.set_xlabel("s, arclength from the tip (mm)", fontsize=8)
    ax.set_ylabel("residual (mm)", fontsize=8)
    ax.tick_params(labelsize=8)
    ax.grid(alpha=0.3)


def _force_marks(ax, result: Result) -> None:
    """``F1``, ``F2``… at the top of the residual panel, inside it, at each force's s; a
    mark that would touch the previous one goes one row lower (close contacts)."""
    x0, x1 = ax.get_xlim()
    width = 0.035 * (x1 - x0)  # a two-character mark at 7 pt on the 8.5 in wide panel
    rows: list[float] = []  # the right end of the last mark of each row
    for k, force in sorted(enumerate(result.forces), key=lambda kf: kf[1].s_mm):
        x = float(np.clip(force.s_mm, x0 + width / 2, x1 - width / 2))
        row = next((r for r, end in enumerate(rows) if x - width / 2 > end), len(rows))
        if row == len(rows):
            rows.append(-np.inf)
        rows[row] = x + width / 2
        ax.annotate(f"F{k + 1}", (x, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(0, -2 - 9 * row), textcoords="offset points", color=FORCE_COLOR,
                    fontsize=7, ha="center", va="top",
                    bbox={"boxstyle": "square,pad=0.1", "fc": "white", "ec": "none",
                          "alpha": 0.8})


# -- sequences ----------------------------------------------------------------------------
# Okabe & Ito's colour-blind-safe palette (yellow and black last: the least legible on
# white and the colour of the axes).
OKABE_ITO = ("#E69F00", "#56B4E9", "#009E73", "#D55E00", "#0072B2", "#CC79A7", "#F0E442",
             "#000000")
UNTRACKED_COLOR = "0.5"


def track_color(track_id: int | None) -> str:
    """The colour of a track: fixed by its id (ids start at 1), so a track keeps its colour
    across plots of the same sequence."""
    if track_id is None:
        return UNTRACKED_COLOR
    return OKABE_ITO[(int(track_id) - 1) % len(OKABE_ITO)]


def _interval(force: dict, key: str, value: str, half: str | None = None) -> tuple[float, float]:
    rng = force.get(key)
    if rng is not None:
        return float(rng[0]), float(rng[1])
    if half is not None and force.get(half) is not None:
        v, h = float(force[value]), float(force[half])
        return v - h, v + h
    return np.nan, np.nan


def track_series(reply: dict) -> tuple[str, dict, list[float]]:
    """A sequence reply's forces by track.

    Returns
    -------
    x_label : str
        ``"time t (s)"`` when every frame has ``t_s``, else ``"frame index"``.
    series : dict track_id -> dict of arrays ``x``, ``magnitude``, ``magnitude_lo``,
        ``magnitude_hi``, ``s``, ``s_lo``, ``s_hi`` (NaN rows where the track is absent
        between two of its frames, so lines and bands break there).
    failed_x : list of the x of the frames that have an ``error``.
    """
    frames = reply.get("frames") or []
    use_t = bool(frames) and all(f.get("t_s") is not None for f in frames)
    x_label = "time t (s)" if use_t else "frame index"

    def x_of(k: int, f: dict) -> float:
        return float(f["t_s"]) if use_t else float(f.get("index", k))

    rows: dict = {}
    failed_x = []
    for k, f in enumerate(frames):
        if "error" in f:
            failed_x.append(x_of(k, f))
            continue
        for force in f.get("forces") or []:
            m_lo, m_hi = _interval(force, "ci95_range_mN", "magnitude_mN", "ci95_mN")
            s_lo, s_hi = _interval(force, "s_ci95_range_mm", "s_mm")
            rows.setdefault(force.get("track_id"), []).append(
                (k, x_of(k, f), float(force["magnitude_mN"]), m_lo, m_hi, float(force["s_mm"]),
                 s_lo, s_hi))
    keys = ("x", "magnitude", "magnitude_lo", "magnitude_hi", "s", "s_lo", "s_hi")
    series = {}
    for tid, pts in rows.items():
        out = []
        for j, p in enumerate(pts):
            if j and p[0] - pts[j - 1][0] > 1:  # absent in between: break the line
                out.append((np.nan,) * len(keys))
            out.append(p[1:])
        arr = np.array(out, dtype=float)
        series[tid] = {key: arr[:, i] for i, key in enumerate(keys)}
    return x_label, dict(sorted(series.items(), key=lambda kv: (kv[0] is None, kv[0] or 0))), \
        failed_x


def _sequence_title(reply: dict, n_tracks: int) -> str:
    frames = reply.get("frames") or []
    failed = sum(1 for f in frames if "error" in f)
    method = next((f.get("solver", {}).get("method") for f in frames if "error" not in f), None)
    text = (f"Contact forces over {len(frames)} frame{'s' * (len(frames) != 1)}: "
            f"{n_tracks} tracked contact{'s' * (n_tracks != 1)}")
    if failed:
        text += f", {failed} frame{'s' * (failed != 1)} not solved"
    return text + (f" (method {method})" if method else "")


def sequence_figure(reply: dict, title: str | None = None):
    """The figure of a sequence reply (``/v1/estimate/sequence`` or ``rodforce track``).

    Top: force magnitude over time per track, with its 95 % interval as a band; bottom:
    the position s (mm from the tip) per track with its 95 % interval. One line per track
    and panel (label ``track N``, gid ``track-N``), coloured by track id; frames that
    could not be solved are marked by dotted grey lines.
    """
    from matplotlib.patches import Patch

    x_label, series, failed_x = track_series(reply)
    fig, (ax_f, ax_s) = plt.subplots(2, 1, figsize=(9.0, 6.4), dpi=120, sharex=True)
    for tid, d in series.items():
        color = track_color(tid)
        name = f"track {tid}" if tid is not None else "untracked"
        gid = f"track-{tid}" if tid is not None else "untracked"
        for ax, y, lo, hi in ((ax_f, d["magnitude"], d["magnitude_lo"], d["magnitude_hi"]),
                              (ax_s, d["s"], d["s_lo"], d["s_hi"])):
            (line,) = ax.plot(d["x"], y, "-o", ms=3.5, lw=1.5, color=color, label=name,
                              zorder=3)
            line.set_gid(gid)
            if np.isfinite(lo).any():
                ax.fill_between(d["x"], lo, hi, color=color, alpha=0.2, lw=0, zorder=2)
    for ax in (ax_f, ax_s):
        for k, x in enumerate(failed_x):
            ax.axvline(x, color="0.55", lw=0.9, ls=":", zorder=1,
                       label="frame not solved" if k == 0 else None)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    ax_f.set_ylabel("force magnitude |F| (mN)", fontsize=8)
    ax_f.set_ylim(bottom=0)
    ax_s.set_ylabel("contact position s, from the tip (mm)", fontsize=8)
    ax_s.set_xlabel(x_label, fontsize=8)
    if not series:
        ax_f.text(0.5, 0.5, "no contact found in any frame", transform=ax_f.transAxes,
                  ha="center", va="center", fontsize=9, color="0.35")
    handles, labels = ax_f.get_legend_handles_labels()
    if series:
        handles.append(Patch(color="0.5", alpha=0.3, lw=0))
        labels.append("95 % interval")
    if handles:
        ax_f.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7.5,
                    frameon=False, handlelength=1.5)
    fig.suptitle(title or _sequence_title(reply, len([t for t in series if t is not None])),
                 fontsize=10)
    fig.tight_layout()
    return fig


def plot_sequence(reply: dict, path: str, title: str | None = None) -> None:
    """Write the PNG of a sequence reply to ``path`` (see :func:`sequence_figure`)."""
    fig = sequence_figure(reply, title)
    fig.savefig(path)
    plt.close(fig)
