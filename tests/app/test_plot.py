"""app/plot/: the frame picture is drawn, non-trivial, with the forces on it."""

from __future__ import annotations

import json

import matplotlib.image as mpimg
import numpy as np
import pytest

from rodforce.app.cli import main as cli_main
from rodforce.app.plot import plot_frame
from rodforce.solver.evaluation.runs import problem_from_case
from rodforce.solver.methods.estimate import estimate
from tests.helpers import sequence_reply

RED = np.array([0.839, 0.153, 0.157])  # tab:red, the estimated forces


def _red_pixels(img: np.ndarray) -> int:
    rgb = img[..., :3].astype(float)
    if rgb.max() > 1.0:
        rgb = rgb / 255.0
    return int(np.count_nonzero(np.linalg.norm(rgb - RED, axis=-1) < 0.12))


def _check_png(path, min_height: int = 500) -> np.ndarray:
    assert path.exists() and path.stat().st_size > 30_000
    img = mpimg.imread(path)
    h, w = img.shape[:2]
    assert w >= 800 and h >= min_height
    assert float(img[..., :3].std()) > 0.02  # not a blank canvas
    return img


@pytest.mark.parametrize("family", ["planar", "3d"])
def test_plot_frame_draws_shape_and_forces(cases, family, tmp_path):
    case = cases(5, 1, family)[0]
    pts = case.noisy_points(0.1, np.random.default_rng(5))
    problem = problem_from_case(case, pts, method="known")
    result = estimate(problem)
    truth = {"forces_mN": case.true_forces_mN,
             "positions_mm": np.stack([np.interp(case.true_s_mm, case.sim.s_mm,
                                                 case.sim.points_mm[:, j])
                                       for j in range(case.dim)], 1)}
    path = tmp_path / f"{family}.png"
    plot_frame(problem, result, str(path), truth=truth)
    img = _check_png(path, min_height=700 if family == "3d" else 500)
    assert _red_pixels(img) > 200  # arrows and labels of the estimated forces

    # without forces (and without a fitted shape) it still draws, with nothing red
    result.forces, result.fitted_points_mm = [], None
    empty = tmp_path / f"{family}_empty.png"
    plot_frame(problem, result, str(empty))
    assert _red_pixels(mpimg.imread(empty)) < 20


def test_cli_plot_writes_png(cases, tmp_path, capsys):
    case = cases(5, 1, "planar")[0]
    pts = case.noisy_points(0.1, np.random.default_rng(6))
    req = {"centerline": {"points": pts.tolist()},
           "instrument": {"bending_stiffness_Nmm2": [list(r) for r in case.ei_table]},
           "contacts": {"known_positions_mm": case.true_s_mm.tolist()},
           "friction": {"coefficient": case.mu}, "method": "known"}
    src, out = tmp_path / "frame.json", tmp_path / "frame.png"
    src.write_text(json.dumps(req))
    assert cli_main(["plot", str(src), "-o", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    assert _red_pixels(_check_png(out)) > 200


def test_estimated_positions_show_their_interval(cases):
    """A search method's force is labelled with its position interval, and the stretch
    of the shape inside it is the one drawn as a band (ends at lo and hi)."""
    from rodforce.app.plot.common import force_label
    from rodforce.app.plot.view import interval_segments

    case = cases(5, 1, "planar")[0]
    pts = case.noisy_points(0.1, np.random.default_rng(5))
    result = estimate(problem_from_case(case, pts, method="global"))
    assert result.forces
    segments = interval_segments(result, result.fitted_points_mm)
    assert len(segments) == len(result.forces)
    s = np.asarray(result.s_nodes_mm)
    for force, seg in zip(result.forces, segments, strict=True):
        lo, hi = force.s_ci95_range_mm
        assert f"(95 %: {lo:.1f}–{hi:.1f})" in force_label(force, 0)
        ends = [np.interp(v, s, result.fitted_points_mm[:, 0]) for v in (lo, hi)]
        assert np.allclose(seg[[0, -1], 0], ends)
        length = np.sum(np.linalg.norm(np.diff(seg, axis=0), axis=1))
        assert abs(length - (hi - lo)) < 0.02 * (hi - lo) + 0.05  # arclength ≈ hi − lo


# -- sequences ----------------------------------------------------------------------------
def test_sequence_figure_draws_one_line_per_track_with_bands():
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import to_hex

    from rodforce.app.plot import OKABE_ITO, sequence_figure, track_color

    fig = sequence_figure(sequence_reply())
    try:
        ax_f, ax_s = fig.axes[:2]
        for ax in (ax_f, ax_s):
            lines = [ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith("track-")]
            assert sorted(ln.get_gid() for ln in lines) == ["track-1", "track-2"]
            assert sorted(ln.get_label() for ln in lines) == ["track 1", "track 2"]
            for ln in lines:
                tid = int(ln.get_gid().split("-")[1])
                assert to_hex(ln.get_color()) == to_hex(track_color(tid)) == \
                    OKABE_ITO[tid - 1].lower()
            # a line breaks where its track is absent (track 2 in frame 2) and at the
            # unsolved frame 3: one gap in each
            for ln in lines:
                x = np.asarray(ln.get_xdata(), float)
                assert int(np.isnan(x).sum()) == 1
                assert len(x) == {"track-1": 6, "track-2": 5}[ln.get_gid()]
            bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
            assert len(bands) == 2  # one 95 % band per track
            # the unsolved frame is marked at its time
            marks = [ln for ln in ax.get_lines() if ln.get_label() == "frame not solved"]
            assert len(marks) == 1 and marks[0].get_xdata()[0] == pytest.approx(3 / 15)
        t1 = next(ln for ln in ax_f.get_lines() if ln.get_gid() == "track-1")
        assert list(t1.get_xdata()[:3]) == pytest.approx([0.0, 1 / 15, 2 / 15])
        assert ax_s.get_xlabel() == "time t (s)"
        assert "(mN)" in ax_f.get_ylabel() and "(mm)" in ax_s.get_ylabel()
        title = fig._suptitle.get_text()
        assert "6 frames" in title and "2 tracked contacts" in title and "1 frame not" in title
    finally:
        plt.close(fig)

    # without t_s the x axis is the frame index
    reply = sequence_reply()
    for f in reply["frames"]:
        f["t_s"] = None
    fig = sequence_figure(reply)
    try:
        assert fig.axes[1].get_xlabel() == "frame index"
        t1 = next(ln for ln in fig.axes[0].get_lines() if ln.get_gid() == "track-1")
        assert list(t1.get_xdata()[:3]) == [0.0, 1.0, 2.0]
    finally:
        plt.close(fig)


def test_track_colours_are_stable_and_colour_blind_safe():
    from rodforce.app.plot import OKABE_ITO, track_color

    assert len(set(OKABE_ITO)) == 8
    assert [track_color(t) for t in (1, 2, 9)] == [OKABE_ITO[0], OKABE_ITO[1], OKABE_ITO[0]]


def test_cli_plot_of_a_sequence_reply_and_request(tmp_path, capsys):
    reply_file, out = tmp_path / "reply.json", tmp_path / "reply.png"
    reply_file.write_text(json.dumps(sequence_reply()))
    assert cli_main(["plot", str(reply_file), "-o", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    img = mpimg.imread(out)
    assert out.stat().st_size > 20_000 and img.shape[1] >= 900
    assert float(img[..., :3].std()) > 0.02

    # a request is tracked first (as rodforce track does), then drawn
    from rodforce.solver.evaluation.sequences import make_sequences

    seq = make_sequences(13, 1, "held_pushed", n_frames=4)[0]
    req = seq.to_request(seq.noisy_frames(np.random.default_rng(13)),
                         tracking={"window_frames": 2})
    src, png = tmp_path / "sequence.json", tmp_path / "sequence.png"
    src.write_text(json.dumps(req))
    assert cli_main(["plot", str(src), "-o", str(png)]) == 0
    assert png.exists() and png.stat().st_size > 20_000


# -- readable frames: axes in the input's frame, words in the title, no overlaps -----------
LONG_WARNINGS = [
    "centerline: the points were read from the last to the first (order auto decided that "
    "the tip is the last point); check the order of the exported centerline",
    "friction: a rule the data contradict: the residual falls by 41 sigma^2 without the "
    "friction and sliding rules; the wall may be lubricated or the sliding direction wrong",
    "time_limit_ms: capped at 5000 ms by the server",
    "centerline.slicer_markups: skipped 2 control point(s) without a defined position",
]


def _frame(cases, family: str, method: str, seed: int = 5, warnings: bool = False):
    case = cases(seed, 1, family)[0]
    pts = case.noisy_points(0.1, np.random.default_rng(seed))
    problem = problem_from_case(case, pts, method=method)
    result = estimate(problem)
    if warnings:
        result.warnings = list(result.warnings) + LONG_WARNINGS
    return problem, result


def _drawn_texts(fig) -> list:
    """(text, box) of every text the renderer actually draws (tick labels outside the
    view, texts of hidden axes and empty strings are not drawn)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    seen: dict = {}
    draw_text = renderer.draw_text

    def spy(gc, x, y, s, prop, angle, ismath=False, mtext=None):
        if mtext is not None and s.strip():
            seen[id(mtext)] = mtext
        return draw_text(gc, x, y, s, prop, angle, ismath=ismath, mtext=mtext)

    renderer.draw_text = spy
    try:
        fig.canvas.draw()
        assert fig.canvas.get_renderer() is renderer
    finally:
        del renderer.draw_text
    return [(t, t.get_window_extent(renderer)) for t in seen.values()]


def _overlapping(boxes) -> list[tuple[str, str]]:
    out = []
    for i, (ta, a) in enumerate(boxes):
        for tb, b in boxes[i + 1:]:
            if a.x0 < b.x1 - 1 and b.x0 < a.x1 - 1 and a.y0 < b.y1 - 1 and b.y0 < a.y1 - 1:
                out.append((ta.get_text()[:40], tb.get_text()[:40]))
    return out


def _view_axes(fig) -> list:
    """The axes of the wire's views (equal aspect)."""
    return [ax for ax in fig.axes if ax.axison and ax.get_aspect() == 1.0]


@pytest.mark.parametrize("family, method, frame", [
    ("planar", "known", "xyz"), ("3d", "known", "xyz"), ("3d", "global", "LPS"),
    ("three_forces", "global", "xyz")])
def test_no_two_texts_of_a_frame_overlap(cases, family, method, frame):
    import matplotlib.pyplot as plt

    from rodforce.app.plot import frame_figure

    problem, result = _frame(cases, family, method, warnings=True)
    fig = frame_figure(problem, result, frame=frame)
    try:
        boxes = _drawn_texts(fig)
        assert len(boxes) > 40  # ticks, labels, tags, key, table, footer
        assert _overlapping(boxes) == []
        # every force tag lies inside its view
        renderer = fig.canvas.get_renderer()
        for ax in _view_axes(fig):
            inside = ax.get_window_extent(renderer)
            tags = [t for t in ax.texts if t.get_text().startswith("F")]
            assert len(tags) == len(result.forces)
            for t in tags:
                b = t.get_window_extent(renderer)
                assert inside.x0 <= b.x0 and b.x1 <= inside.x1
                assert inside.y0 <= b.y0 and b.y1 <= inside.y1
    finally:
        plt.close(fig)


@pytest.mark.parametrize("family, frame, names", [
    ("planar", "xyz", {"x (mm)", "y (mm)"}),
    ("3d", "xyz", {"x (mm)", "y (mm)", "z (mm)"}),
    ("3d", "LPS", {"L: x, to the patient's left (mm)", "P: y, posterior (mm)",
                   "S: z, superior (mm)"}),
])
def test_frame_axes_are_named_in_the_input_frame(cases, family, frame, names):
    import matplotlib.pyplot as plt

    from rodforce.app.plot import frame_figure

    problem, result = _frame(cases, family, "known")
    fig = frame_figure(problem, result, frame=frame)
    try:
        views = _view_axes(fig)
        assert len(views) == (1 if family == "planar" else 2)
        labels = {lab for ax in views for lab in (ax.get_xlabel(), ax.get_ylabel())}
        assert labels == names  # 3D: the two views use all three axes, by their names
        assert not any("principal" in lab for lab in labels)
        if family == "3d":  # the side view shares the main view's horizontal axis
            assert views[0].get_xlabel() == views[1].get_xlabel()
            assert views[0].get_xlim() == pytest.approx(views[1].get_xlim())
            if frame == "LPS":
                assert all(ax.get_title(loc="left").endswith(")") for ax in views)
    finally:
        plt.close(fig)


def test_3d_views_are_coordinate_planes_closest_to_the_wire():
    from rodforce.app.plot.common import projections

    s = np.linspace(0, 1, 50)
    pts = np.stack([100 * s, 3 * s**2, 40 * s**2], 1)  # nearly in the x-z plane
    (p1, x1, y1, v1), (p2, x2, y2, v2) = projections(pts, "LPS")
    assert np.array_equal(p1, np.eye(3)[:, [0, 2]]) and np.array_equal(p2, np.eye(3)[:, [0, 1]])
    assert (x1, y1) == ("L: x, to the patient's left (mm)", "S: z, superior (mm)")
    assert v1 == "frontal view (along P)" and v2 == "axial view (along S)"


def test_title_says_what_was_found_in_words_and_the_footer_how(cases):
    import matplotlib.pyplot as plt

    from rodforce.app.plot import frame_figure, frame_title

    problem, result = _frame(cases, "planar", "known")
    title = frame_title(result)
    top = max(result.forces, key=lambda f: f.magnitude_mN)
    assert title.startswith(f"{len(result.forces)} contact forces on the instrument")
    assert f"{top.magnitude_mN:.1f} mN at {top.s_mm:.1f} mm from the tip" in title
    assert "positions given" in title and "mm rms" in title
    for word in (result.backend, result.method, result.status, "ms,", "solver"):
        assert word not in title.replace("positions given", ""), word
    fig = frame_figure(problem, result)
    try:
        assert fig._suptitle.get_text() == title
        footer = " ".join(t.get_text() for ax in fig.axes for t in ax.texts)
        assert f"method {result.method} (solver {result.backend}" in footer
    finally:
        plt.close(fig)
    result.forces, result.status = [], "time_limit"
    title = frame_title(result)
    assert title.startswith("No contact force found")
    assert "time limit" in title


def test_every_warning_is_shown_in_full(cases):
    import matplotlib.pyplot as plt

    from rodforce.app.plot import frame_figure

    problem, result = _frame(cases, "planar", "known", warnings=True)
    fig = frame_figure(problem, result)
    try:
        text = " ".join(t.get_text() for ax in fig.axes for t in ax.texts)
        flat = " ".join(text.replace("•", " ").split())
        assert f"Warnings ({len(result.warnings)}):" in text
        for w in result.warnings:
            assert " ".join(w.split()) in flat, w
    finally:
        plt.close(fig)


def test_forces_table_has_each_force_with_one_decimal(cases):
    import matplotlib.pyplot as plt
    from matplotlib.table import Table

    from rodforce.app.plot import frame_figure

    problem, result = _frame(cases, "planar", "global")
    fig = frame_figure(problem, result)
    try:
        (table,) = [c for ax in fig.axes for c in ax.get_children() if isinstance(c, Table)]
        cells = table.get_celld()
        for k, f in enumerate(result.forces, start=1):
            assert cells[k, 0].get_text().get_text() == f"F{k}"
            assert cells[k, 1].get_text().get_text() == f"{f.magnitude_mN:.1f}"
            lo, hi = f.s_ci95_range_mm
            assert cells[k, 4].get_text().get_text() == f"{lo:.1f}–{hi:.1f}"
    finally:
        plt.close(fig)


def test_frame_of_request_names_slicer_input_lps():
    from rodforce.app.plot import frame_of_request
    from tests.helpers import EXAMPLES

    assert frame_of_request(json.loads((EXAMPLES / "frame_slicer.json").read_text())) == "LPS"
    assert frame_of_request(json.loads((EXAMPLES / "frame_known.json").read_text())) == "xyz"
    assert frame_of_request({}) == "xyz" and frame_of_request([]) == "xyz"
