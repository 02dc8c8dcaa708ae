"""Labels placed so that no two texts overlap and every label stays inside its axes
(tests/app/test_plot.py checks every text box of a frame's figure)."""

from __future__ import annotations

import numpy as np


def _overlap(a, b, pad: float = 1.0) -> bool:
    return a.x0 < b.x1 + pad and b.x0 < a.x1 + pad and a.y0 < b.y1 + pad and b.y0 < a.y1 + pad


def declutter(ax, texts) -> None:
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


def fit_texts(fig, views: list[tuple], passes: int = 4) -> None:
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


def hide_colliding_ticks(fig) -> None:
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
