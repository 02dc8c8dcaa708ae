"""The unit plausibility checks (``centerline.units``) stay silent on realistic frames and
speak on coordinates in the wrong unit (rodforce.solver.methods.input_checks)."""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.solver.evaluation.runs import problem_from_case
from rodforce.solver.evaluation.synthetic import FAMILIES, make_cases
from rodforce.solver.methods.common import build_model, point_noise_mm
from rodforce.solver.methods.input_checks import (
    MAX_PLAUSIBLE_NOISE_MM,
    MIN_PLAUSIBLE_BEND_RADIUS_MM,
    bend_window_mm,
    input_notes,
    tightest_bend,
)
from rodforce.solver.model.preprocess import prepare
from rodforce.solver.problem import Smoothing
from tests.helpers import jtip_frame

UNITS = "centerline.units"


def _units_notes(points: np.ndarray, smoothing: Smoothing | None = None) -> list[str]:
    from rodforce.solver.problem import Problem

    problem = Problem(points_mm=points, stiffness_table=np.array([[0.0, 600.0], [200.0, 600.0]]),
                      smoothing=smoothing or Smoothing())
    return [n for n in input_notes(problem, build_model(problem)) if n.startswith(UNITS)]


def test_no_units_warning_on_realistic_simulated_frames():
    """Five families × 0, 0.1 and 0.25 mm noise × 20 frames: no ``centerline.units``
    warning, and the measured values keep their distance from the thresholds (measured:
    noise ≤ 0.29 mm, bend radius with the noise discounted ≥ 25 mm)."""
    noise, bends, fired = [], [], []
    for fi, family in enumerate(FAMILIES):
        cases = make_cases(100 + fi, 20, family)
        for sigma in (0.0, 0.1, 0.25):
            rng = np.random.default_rng(int(1000 * sigma) + fi)
            for case in cases:
                problem = problem_from_case(case, case.noisy_points(sigma, rng))
                model = build_model(problem)
                noise.append(point_noise_mm(model))
                bends.append(tightest_bend(model.cl, problem.smoothing).upper_mm)
                fired += [(family, sigma, n) for n in input_notes(problem, model)
                          if n.startswith(UNITS)]
    assert len(noise) == 300
    assert fired == []
    assert max(noise) < MAX_PLAUSIBLE_NOISE_MM / 2.5
    assert min(bends) > 10 * MIN_PLAUSIBLE_BEND_RADIUS_MM


@pytest.mark.parametrize("radius_mm", [1.5, 2.0, 3.0])
@pytest.mark.parametrize("sigma", [0.0, 0.1, 0.25])
def test_a_j_tip_in_mm_is_plausible_and_in_cm_or_inches_is_not(radius_mm, sigma):
    """A J-tip (R = 1.5–3 mm, the tightest bend made on purpose) passes in mm; the same
    frame in cm or inches bends tighter than any wire: the bend warning, at the tip."""
    points, _ = jtip_frame(radius_mm)
    points = points + np.random.default_rng(int(10 * radius_mm)).normal(0, sigma, points.shape)
    assert _units_notes(points) == []
    for per_mm in (10.0, 25.4):
        notes = _units_notes(points / per_mm)
        assert len(notes) == 1, notes
        assert notes[0].startswith(f"{UNITS}: the centerline bends with a radius of ")
        at = float(notes[0].split(" at ")[1].split(" mm from the tip")[0])
        assert at < np.pi * radius_mm / per_mm + 1.0  # on the hook


@pytest.mark.parametrize("radius", [0.1, 0.3, 1.0, 2.0, 5.0, 20.0])
def test_the_bend_of_a_circle_is_its_radius(radius):
    """Exact on a circle longer than the smoothing window (4 mm); on a shorter one the
    smoothed arclength cuts the corner and the radius reads up to 10 % tight."""
    t = np.linspace(0.0, 1.5 * np.pi, 600)
    circle = radius * np.stack([np.cos(t), np.sin(t)], axis=1)
    bend = tightest_bend(prepare(circle, Smoothing()))
    if 1.5 * np.pi * radius > 8.0:
        assert bend.radius_mm == pytest.approx(radius, rel=0.005)
    else:
        assert 0.9 * radius < bend.radius_mm <= radius
    assert bend.upper_mm >= bend.radius_mm


def test_the_bend_ignores_the_requested_smoothing():
    """``smoothing: none`` does not turn noise into bends (the arclength is that of the
    default smoothing)."""
    case = make_cases(5, 1, "planar")[0]
    points = case.noisy_points(0.25, np.random.default_rng(5))
    assert _units_notes(points, Smoothing(method="none")) == []
    assert _units_notes(points, Smoothing(window_mm=1.0)) == []


def test_the_bend_window_grows_with_the_noise():
    assert bend_window_mm(0.25, 0.376) == pytest.approx(3.63, abs=0.01)
    assert bend_window_mm(0.01, 0.376) == pytest.approx(3 * 0.376)  # three spacings
    assert bend_window_mm(0.01, 0.0376) == pytest.approx(0.63, abs=0.01)


def test_noise_of_a_tenth_of_a_mm_unit_is_said_and_quoted():
    """A short centerline (400 mm in the wrong unit: the length check is silent) in
    0.1 mm with 0.25 mm of noise: the points scatter by ~2.5 'mm'."""
    case = make_cases(3, 1, "planar")[0]
    keep = case.sim.s_mm <= 40.0
    points = case.noisy_points(0.25, np.random.default_rng(3))[keep]
    assert _units_notes(points) == []
    notes = _units_notes(points * 10.0)
    assert len(notes) == 1 and notes[0].startswith(f"{UNITS}: the points scatter by "), notes
    quoted = float(notes[0].split("scatter by ")[1].split(" mm")[0])
    assert 1.8 < quoted < 3.5
