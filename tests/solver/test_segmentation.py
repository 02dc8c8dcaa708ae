"""Centerlines segmented from simulated X-ray images (:mod:`rodforce.solver.evaluation.imaging`).

The segmented curve is pixel-quantized (0.25 mm/px) and its error is correlated along the
wire: it must still lie within about a pixel of the simulated shape, run tip → base, and
give ``known`` forces whose 95 % magnitude intervals hold the truth.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial import cKDTree

pytest.importorskip("skimage")

from rodforce.solver.evaluation.imaging import (  # noqa: E402
    PIXEL_MM,
    known_problem,
    orient_tip_first,
    segmented_points,
    shifted_positions,
)
from rodforce.solver.evaluation.runs import score_result  # noqa: E402
from rodforce.solver.methods.estimate import estimate  # noqa: E402

# Seeds distinct from benchmarks/segmentation.py (cases 3036/3038/3042, image noise 5).
SHAPE_SEEDS = {"planar": 5101, "soft_tip": 5102, "three_forces": 5103}
COVERAGE_SEEDS = {"planar": 5201, "soft_tip": 5202, "three_forces": 5203}
COVERAGE_FRAMES = 80  # per family
IMAGE_SEED = 29


def _project(case, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (mm) of each point to the simulated curve and the arclength (mm) of its
    nearest point on it (the curve resampled every 0.01 mm)."""
    s = case.sim.s_mm
    ss = np.arange(0.0, s[-1] + 1e-9, 0.01)
    dense = np.stack([np.interp(ss, s, case.sim.points_mm[:, k]) for k in range(2)], axis=1)
    dist, idx = cKDTree(dense).query(points_mm)
    return dist, ss[idx]


@pytest.mark.parametrize("family", list(SHAPE_SEEDS))
def test_segmented_centerline_is_within_a_pixel_and_runs_tip_to_base(cases, family) -> None:
    rng = np.random.default_rng(IMAGE_SEED)
    for case in cases(SHAPE_SEEDS[family], 2, family):
        seg = segmented_points(case, rng)
        assert seg is not None
        pts, short = seg
        assert pts.ndim == 2 and pts.shape[1] == 2 and len(pts) > 500
        dist, s_on_curve = _project(case, pts)
        length = case.sim.s_mm[-1]
        print(f"{family}: {len(pts)} points, mean distance {dist.mean():.3f} mm, "
              f"max {dist.max():.3f} mm, tip shortfall {short:.2f} mm")
        assert dist.mean() <= PIXEL_MM
        assert dist.max() <= 2 * PIXEL_MM
        # tip → base: starts at the tip, ends at the base, arclength increasing throughout
        assert np.all(np.diff(s_on_curve) > 0)
        assert s_on_curve[0] <= 2.0 and s_on_curve[-1] >= length - 2.0
        assert short == pytest.approx(np.linalg.norm(pts[0] - case.sim.points_mm[0]))
        assert short <= 2.0


def test_orientation_and_shifted_positions() -> None:
    line = np.stack([np.linspace(0.0, 10.0, 11), np.zeros(11)], axis=1)
    pts, short = orient_tip_first(line[::-1], np.array([-0.5, 0.0]))
    np.testing.assert_array_equal(pts, line)
    assert short == pytest.approx(0.5)
    assert shifted_positions(np.array([0.2, 30.0]), 0.5) == (0.0, pytest.approx(29.5))


def test_module_imports_without_scikit_image() -> None:
    code = ("import sys; sys.modules['skimage'] = None\n"
            "import rodforce.solver.evaluation.imaging as m; print(m.PIXEL_MM)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


@pytest.mark.slow
def test_known_intervals_cover_on_segmented_centerlines(cases) -> None:
    """``known`` at the true positions (moved by the tip shortfall) on segmented curves:
    the 95 % magnitude intervals hold the truth >= 90 % of the time, and forces >= 50 mN
    are within 5 % on average."""
    rng = np.random.default_rng(IMAGE_SEED)
    covered, rel_big = [], []
    frames = skipped = 0
    for family, seed in COVERAGE_SEEDS.items():
        for case in cases(seed, COVERAGE_FRAMES, family):
            frames += 1
            seg = segmented_points(case, rng)
            if seg is None:
                skipped += 1
                continue
            score = score_result(case, estimate(known_problem(case, *seg)))
            assert score.n_est == score.n_true
            covered.extend(score.magnitude_covered)
            rel_big.extend(score.relative_error_pct[score.true_magnitude >= 50.0])
    covered = np.asarray(covered)
    coverage = float(np.mean(covered))
    rel = float(np.mean(rel_big))
    print(f"segmented ({PIXEL_MM} mm/px), {frames - skipped}/{frames} frames: magnitude 95 % "
          f"coverage {100 * coverage:.1f} % of {len(covered)} forces; mean rel. error of "
          f"forces >= 50 mN {rel:.2f} % ({len(rel_big)} forces)")
    assert skipped <= frames // 20
    assert np.all(np.isfinite(covered)) and len(covered) >= 300
    assert rel <= 5.0
    assert coverage >= 0.90
