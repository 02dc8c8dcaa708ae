"""The panels of a frame's figure below the view: the fit residual along s (0.1 mm of
misfit is invisible on a 200 mm shape, and a systematic bump there is what a missed or
misplaced force leaves) and the table of the forces."""

from __future__ import annotations

import numpy as np

from rodforce.app.plot.common import FORCE_COLOR, arclength, magnitude_interval
from rodforce.solver.problem import Result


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


def force_table(ax, result: Result, scale: float, min_len: float) -> None:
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
        rows.append([f"F{k + 1}", f"{f.magnitude_mN:.1f}", magnitude_interval(f),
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


def residual_panel(ax, pts: np.ndarray, fitted: np.ndarray, result: Result) -> None:
    """The fit residual along s in ``ax``: per point, its 5 mm moving average, the
    estimated noise, and each force's s with its 95 % interval."""
    res, what = _residual(pts, fitted)
    s = (np.asarray(result.s_nodes_mm, float)
         if result.s_nodes_mm is not None and len(result.s_nodes_mm) == len(pts)
         else arclength(pts))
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
