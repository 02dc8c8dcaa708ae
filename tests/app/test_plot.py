"""app/plot.py: the frame picture is drawn, non-trivial, with the forces on it."""

from __future__ import annotations

import json

import matplotlib.image as mpimg
import numpy as np
import pytest

from rodforce.app.cli import main as cli_main
from rodforce.app.plot import plot_frame
from rodforce.solver.evaluation.runs import problem_from_case
from rodforce.solver.methods.estimate import estimate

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
    from rodforce.app.plot import _interval_segments, _label

    case = cases(5, 1, "planar")[0]
    pts = case.noisy_points(0.1, np.random.default_rng(5))
    result = estimate(problem_from_case(case, pts, method="global"))
    assert result.forces
    segments = _interval_segments(result, result.fitted_points_mm)
    assert len(segments) == len(result.forces)
    s = np.asarray(result.s_nodes_mm)
    for force, seg in zip(result.forces, segments, strict=True):
        lo, hi = force.s_ci95_range_mm
        assert f"(95 %: {lo:.1f}–{hi:.1f})" in _label(force, 0)
        ends = [np.interp(v, s, result.fitted_points_mm[:, 0]) for v in (lo, hi)]
        assert np.allclose(seg[[0, -1], 0], ends)
        length = np.sum(np.linalg.norm(np.diff(seg, axis=0), axis=1))
        assert abs(length - (hi - lo)) < 0.02 * (hi - lo) + 0.05  # arclength ≈ hi − lo
