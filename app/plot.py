"""``rodforce plot``: draw one frame's estimate, or a sequence's tracks, as a PNG
(matplotlib Agg, no display).

The top panel shows the measured centerline, the model's fitted shape, the tip and
base, and one arrow per force (pointing at the contact: it is the push of the
surroundings on the instrument), its length proportional to the magnitude and its label
giving magnitude (mN) with its 95 % interval, and position s (mm from the tip) with its
95 % interval, which is also drawn as a band along the fitted shape. 3D
frames are drawn in the plane of their two largest principal directions, with a side
view (largest and smallest) below it, both at equal scale so directions are true.
The bottom panel shows the fit residual along s: 0.1 mm of misfit is invisible on a
200 mm shape, and a systematic bump there is what a missed or misplaced force leaves.

A sequence (:func:`plot_sequence`, the reply of ``/v1/estimate/sequence`` or
``rodforce track``) is drawn as two panels over time: each track's force magnitude and
its position s, each with its 95 % interval as a band, one colour per track id from the
Okabe–Ito palette (colour-blind safe); frames that could not be solved are marked.
"""

from __future__ import annotations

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


def _projections(points: np.ndarray) -> list[tuple[np.ndarray, str, str]]:
    """Views as (P (d, 2), x label, y label): identity for 2D, two principal planes for 3D."""
    if points.shape[1] == 2:
        return [(np.eye(2), "x (mm)", "y (mm)")]
    _, _, vt = np.linalg.svd(points - points.mean(axis=0), full_matrices=False)
    return [(vt[[0, 1]].T, "principal axis 1 (mm)", "principal axis 2 (mm)"),
            (vt[[0, 2]].T, "principal axis 1 (mm)", "principal axis 3 (mm), side view")]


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


def _label(force, k: int) -> str:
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


def _declutter(ax, texts) -> None:
    """Move labels apart (vertically, in display space) until their boxes do not overlap."""
    fig = ax.figure
    renderer = fig.canvas.get_renderer()
    placed = []
    for txt in texts:
        for _ in range(20):
            box = txt.get_window_extent(renderer).expanded(1.05, 1.1)
            hit = next((b for b in placed if box.overlaps(b)), None)
            if hit is None:
                break
            dy = hit.y0 - box.y1 - 2 if box.y0 < hit.y0 else hit.y1 - box.y0 + 2
            x, y = ax.transData.transform(txt.get_position())
            txt.set_position(ax.transData.inverted().transform((x, y + dy)))
        placed.append(txt.get_window_extent(renderer))


def _include_texts(ax, texts) -> None:
    """Grow the data limits so that the label boxes lie inside the axes."""
    renderer = ax.figure.canvas.get_renderer()
    inv = ax.transData.inverted()
    corners = []
    for txt in texts:
        b = txt.get_window_extent(renderer).expanded(1.08, 1.15)
        corners += [inv.transform((b.x0, b.y0)), inv.transform((b.x1, b.y1))]
    if corners:
        ax.update_datalim(np.array(corners))
        ax.autoscale_view()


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
            texts.append(ax.text(*pos, _label(force["obj"], k), color=color,
                                 fontsize=7.5, ha=ha, va=va, zorder=5,
                                 bbox={"boxstyle": "round,pad=0.25", "fc": "white",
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


def plot_frame(
    problem: Problem,
    result: Result,
    path: str,
    title: str | None = None,
    truth: dict | None = None,
) -> None:
    """Write a PNG of the frame to ``path``.

    Parameters
    ----------
    problem, result : the frame's input and estimate.
    path : output file (PNG).
    title : overrides the default title (method, backend, status, fit).
    truth : optional ground truth to draw as dashed green arrows, with keys
        ``forces_mN`` (K, d) and ``positions_mm`` (K, d) (e.g. from a simulated case).
    """
    pts = np.asarray(problem.points_mm, float)
    views = _projections(pts)
    fitted = None if result.fitted_points_mm is None else np.asarray(result.fitted_points_mm)
    forces = _forces_as_dicts(result)
    true_forces = _truth_as_dicts(truth)
    span = float(np.ptp(pts, axis=0).max()) or 1.0
    mags = [np.linalg.norm(f["force_mN"]) for f in forces + true_forces]
    max_mag = max(mags, default=0.0)
    scale = ARROW_FRACTION * span / max_mag if max_mag > 0 else 0.0
    min_len = MIN_ARROW_FRACTION * span
    geoms, extents = [], []
    for P, _, _ in views:
        g = (_arrow_geometry(P, forces, scale, min_len),
             _arrow_geometry(P, true_forces, scale, min_len))
        geoms.append(g)
        extents.append(_view_extent(pts @ P, g, min_len))
    # Panel heights follow the views' aspect (equal scale), so a long flat wire does
    # not float in an empty square.
    width_in = 8.5
    heights = []
    for e in extents:
        w, h = np.ptp(e, axis=0) * 1.15 + 1e-9
        heights.append(float(np.clip(0.85 * width_in * h / w, 1.6, 7.0)))
    if fitted is not None:
        heights.append(2.4)
    fig, axes = plt.subplots(len(heights), 1, figsize=(width_in, 0.5 + 0.5 * len(heights)
                                                       + sum(heights)),
                             gridspec_kw={"height_ratios": heights}, dpi=120, squeeze=False)
    axes = axes[:, 0]
    for ax in axes[1:len(views)]:
        ax.sharex(axes[0])  # the 3D side view lines up with the plan view
    clutter = []
    for ax, (P, xl, yl), (g_est, g_true), ext in zip(axes, views, geoms, extents, strict=False):
        m = pts @ P
        ax.plot(m[:, 0], m[:, 1], ".", ms=2, color="0.6", label="measured centerline",
                zorder=1)
        if fitted is not None:
            f = fitted @ P
            ax.plot(f[:, 0], f[:, 1], "-", lw=1.3, color="tab:blue", label="fitted shape",
                    zorder=2)
        ax.plot(*m[0], "o", color="k", ms=5, label="tip (s = 0)", zorder=3)
        ax.plot(*m[-1], "s", color="k", ms=4, mfc="white", label="base", zorder=3)
        for seg in _interval_segments(result, fitted if fitted is not None else pts):
            ax.plot(*(seg @ P).T, "-", lw=6, color=FORCE_COLOR, alpha=0.25,
                    solid_capstyle="butt", zorder=2)
        _draw_arrows(ax, g_true, true_forces, min_len, TRUTH_COLOR, False, "--")
        texts = _draw_arrows(ax, g_est, forces, min_len, FORCE_COLOR, ax is axes[0])
        ax.update_datalim(ext)
        ax.set_aspect("equal", adjustable="datalim")
        ax.margins(0.06)
        ax.autoscale_view()
        ax.set_xlabel(xl, fontsize=8)
        ax.set_ylabel(yl, fontsize=8)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
        if texts:
            clutter.append((ax, texts))
    handles, labels = axes[0].get_legend_handles_labels()
    if forces:
        handles.append(plt.Line2D([], [], color=FORCE_COLOR, lw=2))
        labels.append("estimated force")
    if true_forces:
        handles.append(plt.Line2D([], [], color=TRUTH_COLOR, lw=2, ls="--"))
        labels.append("true force")
    axes[0].legend(handles, labels, loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=7.5,
                   ncol=len(labels), frameon=False, handlelength=1.5, columnspacing=1.2)
    if scale > 0:
        ref_mm = 10.0
        axes[0].text(0.99, 0.01, f"arrow length: {ref_mm:g} mm ≙ {ref_mm / scale:.0f} mN "
                     f"(at least {min_len:.0f} mm)", transform=axes[0].transAxes,
                     ha="right", va="bottom", fontsize=7, color="0.35")
    if fitted is not None:
        _residual_panel(axes[-1], pts, fitted, result)
    n = len(result.forces)
    fig.suptitle(
        title
        or f"{result.method} ({result.backend}, {result.status}): {n} force{'s' * (n != 1)}, "
        f"rms residual {result.rms_residual_mm:.3f} mm, {result.time_ms:.0f} ms",
        fontsize=10,
    )
    if result.warnings:
        note = "; ".join(result.warnings[:2])
        note = note if len(note) <= 140 else note[:137] + "..."
        fig.text(0.01, 0.005, f"warnings: {note}", fontsize=6.5, color="0.35", ha="left",
                 va="bottom")
    fig.tight_layout(rect=(0, 0.015 if result.warnings else 0, 1, 1))
    fig.canvas.draw()  # final limits (equal aspect) before measuring the labels
    for ax, texts in clutter:
        _declutter(ax, texts)
        _include_texts(ax, texts)
    fig.savefig(path)
    plt.close(fig)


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
        ax.text(force.s_mm, 1.0, f"F{k + 1}", color=FORCE_COLOR, fontsize=7, ha="center",
                va="bottom", transform=ax.get_xaxis_transform(), clip_on=False)
    ax.set_xlim(s[0], s[-1])
    ax.set_xlabel("s, arclength from the tip (mm)", fontsize=8)
    ax.set_ylabel("residual (mm)", fontsize=8)
    ax.tick_params(labelsize=8)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=7, ncol=3,
              frameon=False)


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
