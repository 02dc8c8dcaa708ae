"""The figure of one frame's estimate (:func:`plot_frame`, :func:`frame_figure`), drawn
from the top down as:

- a title in words: how many contact forces, the largest, how well the model fits;
- the view of the wire (:mod:`rodforce.app.plot.view`): the measured centerline, the
  model's fitted shape, tip and base, one arrow per force pointing at the contact, its
  length proportional to the magnitude and tagged ``F1 70.8 mN``, and each estimated
  position's 95 % interval as a band along the shape. The axes are those of the input
  at equal scale; a 3D frame is drawn in the coordinate plane closest to the wire's own
  plane, with the side view (the remaining axis) below it
  (:func:`rodforce.app.plot.common.projections`);
- the fit residual along s (:mod:`rodforce.app.plot.panels`);
- the key, a table of the forces (magnitude and its 95 % interval in mN, position s from
  the tip and its 95 % interval in mm) and, at the bottom, how it was computed and every
  warning of the reply, in full.

Labels are placed so that no two texts overlap (:mod:`rodforce.app.plot.layout`).
"""

from __future__ import annotations

import textwrap

import matplotlib.pyplot as plt
import numpy as np

from rodforce.app.plot.common import (
    ARROW_FRACTION,
    FORCE_COLOR,
    MIN_ARROW_FRACTION,
    TRUTH_COLOR,
    projections,
)
from rodforce.app.plot.layout import declutter, fit_texts, hide_colliding_ticks
from rodforce.app.plot.panels import force_table, residual_panel
from rodforce.app.plot.view import (
    arrow_geometry,
    draw_arrows,
    forces_as_dicts,
    interval_segments,
    truth_as_dicts,
    view_extent,
)
from rodforce.solver.problem import Problem, Result

FOOTER_WIDTH_CHARS = 150  # wrap of the warnings at 7 pt on the 8.5 in wide figure
STATUS_WORDS = {
    "time_limit": "the solver stopped at its time limit: the answer may not be the best",
    "inaccurate": "the solver reports its answer as inaccurate",
}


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
    views = projections(pts, frame)
    fitted = None if result.fitted_points_mm is None else np.asarray(result.fitted_points_mm)
    forces = forces_as_dicts(result)
    true_forces = truth_as_dicts(truth)
    span = float(np.ptp(pts, axis=0).max()) or 1.0
    mags = [np.linalg.norm(f["force_mN"]) for f in forces + true_forces]
    max_mag = max(mags, default=0.0)
    scale = ARROW_FRACTION * span / max_mag if max_mag > 0 else 0.0
    min_len = MIN_ARROW_FRACTION * span
    geoms, extents = [], []
    for P, *_ in views:
        g = (arrow_geometry(P, forces, scale, min_len),
             arrow_geometry(P, true_forces, scale, min_len))
        geoms.append(g)
        extents.append(view_extent(pts @ P, g, min_len))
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
        for k, seg in enumerate(interval_segments(result, fitted if fitted is not None
                                                   else pts)):
            ax.plot(*(seg @ P).T, "-", lw=6, color=FORCE_COLOR, alpha=0.25,
                    solid_capstyle="butt", zorder=2,
                    label="95 % interval of the position" if k == 0 else None)
        draw_arrows(ax, g_true, true_forces, min_len, TRUTH_COLOR, False, "--")
        texts = draw_arrows(ax, g_est, forces, min_len, FORCE_COLOR, True)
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
        residual_panel(axes[n_views], pts, fitted, result)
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
    force_table(ax_table, result, scale, min_len)
    ax_foot.axis("off")
    ax_foot.text(0.0, 1.0, "\n".join(footer), fontsize=7, color="0.3", ha="left", va="top",
                 transform=ax_foot.transAxes, linespacing=1.35)
    fig.suptitle(title or frame_title(result), fontsize=10)
    fig.canvas.draw()  # the layout, before measuring the labels
    for ax, texts in clutter:
        declutter(ax, texts)
    fit_texts(fig, [(ax, texts) for ax, texts in clutter if texts])
    hide_colliding_ticks(fig)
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
