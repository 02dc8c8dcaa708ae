"""The figure of a sequence (:func:`plot_sequence`, the reply of ``/v1/estimate/sequence``
or ``rodforce track``): two panels over time, each track's force magnitude and its
position s, each with its 95 % interval as a band, one colour per track id from the
Okabe–Ito palette (colour-blind safe); frames that could not be solved are marked."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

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
