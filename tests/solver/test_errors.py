"""Centerline error models, workstation smoothing, the splits and issue 22's scoring."""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.solver.evaluation.error_split import (
    TRAINING,
    VALIDATION,
    split_models,
    training_cases,
    validation_cases,
)
from rodforce.solver.evaluation.errors import (
    ControlPointSpline,
    GaussianConvolved,
    GCVSpline,
    Matern,
    Sinusoids,
    Smoothed,
    WhiteNoise,
    columns,
    tangents,
)
from rodforce.solver.evaluation.scoring import gated_match, pool_gated, score_gated

N = 532
S = np.linspace(0.0, 200.0, N)


def arc(n: int = N, dim: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A smooth planar (or helical) curve of length ~200 mm: points (n, dim), s (n,)."""
    s = np.linspace(0.0, 200.0, n)
    theta = 0.6 * np.sin(s / 60.0)
    x = np.concatenate([[0.0], np.cumsum(np.cos(theta[1:]) * np.diff(s))])
    y = np.concatenate([[0.0], np.cumsum(np.sin(theta[1:]) * np.diff(s))])
    pts = np.stack([x, y] + ([2.0 * np.sin(s / 50.0)] if dim == 3 else []), axis=1)
    return pts, s


def sample_autocorrelation(errs: list[np.ndarray], lag: int) -> float:
    """Mean over draws and coordinates of sum e_i e_{i+lag} / (n − lag) ÷ mean e²."""
    num = np.mean([np.mean(e[:-lag] * e[lag:]) for e in errs])
    return float(num / np.mean([np.mean(e**2) for e in errs]))


@pytest.mark.parametrize("model", [
    GaussianConvolved(0.1, 30.0), GaussianConvolved(0.2, 5.0, normal_only=True),
    Matern(0.05, 10.0, 1.5), Matern(0.3, 40.0, 2.5, normal_only=True),
    Sinusoids(0.1, (20.0, 60.0)),
])
@pytest.mark.parametrize("dim", [2, 3])
def test_correlated_part_has_the_stated_rms_per_coordinate(model, dim):
    pts, s = arc(dim=dim)
    err = model.draw(pts, s, np.random.default_rng(1)) - pts
    assert np.sqrt(np.mean(err**2)) == pytest.approx(model.rms_mm, rel=1e-9)


def test_white_part_adds_on_top():
    pts, s = arc()
    rms = [np.sqrt(np.mean((GaussianConvolved(0.1, 30.0, white_mm=0.02)
                            .draw(pts, s, np.random.default_rng(i)) - pts) ** 2))
           for i in range(20)]
    assert np.mean(rms) == pytest.approx(np.hypot(0.1, 0.02), rel=0.02)
    err = WhiteNoise(0.1).draw(pts, s, np.random.default_rng(0)) - pts
    assert np.std(err) == pytest.approx(0.1, rel=0.05)


@pytest.mark.parametrize("model", [GaussianConvolved(0.1, 5.0), Matern(0.1, 5.0, 1.5),
                                   Matern(0.1, 8.0, 2.5)])
def test_autocorrelation_along_s_matches_the_kernel(model):
    pts, s = arc()
    step = s[1] - s[0]
    errs = [model.draw(pts, s, np.random.default_rng(i)) - pts for i in range(60)]
    for lag_mm in (model.length_mm, 2 * model.length_mm):
        lag = int(round(lag_mm / step))
        expected = float(model.autocorrelation(lag * step))
        assert sample_autocorrelation(errs, lag) == pytest.approx(expected, abs=0.06)


def test_sinusoid_autocorrelation_turns_negative_at_half_the_wavelength():
    pts, s = arc()
    model = Sinusoids(0.1, (20.0, 20.0))
    errs = [model.draw(pts, s, np.random.default_rng(i)) - pts for i in range(10)]
    lag = int(round(10.0 / (s[1] - s[0])))
    assert sample_autocorrelation(errs, lag) < -0.8
    assert float(model.autocorrelation(10.0)) == pytest.approx(-1.0)


@pytest.mark.parametrize("model", [GaussianConvolved(0.1, 20.0, normal_only=True),
                                   Matern(0.1, 10.0, 1.5, normal_only=True),
                                   Sinusoids(0.1, (10.0, 30.0), normal_only=True)])
@pytest.mark.parametrize("dim", [2, 3])
def test_normal_only_error_is_orthogonal_to_the_tangents(model, dim):
    pts, s = arc(dim=dim)
    err = model.draw(pts, s, np.random.default_rng(3)) - pts
    along = np.sum(err * tangents(pts, s), axis=1)
    assert np.max(np.abs(along)) < 1e-12
    assert np.sqrt(np.mean(err**2)) == pytest.approx(0.1)


def test_gcv_spline_reduces_white_noise():
    pts, s = arc(n=200)
    noisy = WhiteNoise(0.1).draw(pts, s, np.random.default_rng(4))
    smoothed = GCVSpline().smooth(noisy)
    assert smoothed.shape == pts.shape
    # across the wire (a shift along it is no error of the shape)
    t = tangents(pts, s)
    normal = np.stack([-t[:, 1], t[:, 0]], axis=1)
    before = np.sqrt(np.mean(np.sum((noisy - pts) * normal, axis=1) ** 2))
    after = np.sqrt(np.mean(np.sum((smoothed - pts) * normal, axis=1) ** 2))
    assert after < 0.5 * before


@pytest.mark.parametrize("k", [10, 40])
@pytest.mark.parametrize("dim", [2, 3])
def test_control_point_spline_shape_and_fit(k, dim):
    pts, s = arc(dim=dim)
    out = Smoothed(WhiteNoise(0.05), ControlPointSpline(k)).draw(pts, s,
                                                                 np.random.default_rng(5))
    assert out.shape == pts.shape
    assert np.sqrt(np.mean((out - pts) ** 2)) < 0.05
    with pytest.raises(ValueError):
        ControlPointSpline(3).smooth(pts)


def test_splits_are_deterministic_and_disjoint():
    assert split_models(VALIDATION) == split_models(VALIDATION)
    a, b = validation_cases(2), validation_cases(2)
    assert a == b
    pts, s = arc()
    for ca, cb in zip(a[::17], b[::17], strict=True):
        if "Image" in type(ca.model).__name__ or isinstance(ca.model, Smoothed):
            continue
        assert np.array_equal(ca.model.draw(pts, s, ca.rng()), cb.model.draw(pts, s, cb.rng()))
    val = {(c.family, c.frame_seed) for c in a}
    assert not val & {(c.family, c.frame_seed) for c in training_cases(2)}
    assert set(split_models(VALIDATION)).isdisjoint(split_models(TRAINING))


def test_validation_split_covers_the_stated_ranges():
    models = split_models(VALIDATION)
    rows = [columns(m) for m in models]
    assert {"white", "Gaussian conv.", "Matérn 3/2", "Matérn 5/2", "4 sinusoids"} <= {
        r["kernel"] for r in rows}
    assert {"normal", "all"} <= {r["coords"] for r in rows}
    assert {"0", "0.02"} <= {r["white"] for r in rows}
    assert GaussianConvolved(0.1, 30.0, white_mm=0.02) in models
    for m in models:
        base = m.error if isinstance(m, Smoothed) else m
        if hasattr(base, "rms_mm"):
            assert 0.03 <= base.rms_mm <= 0.3
    cases = validation_cases(1)
    assert all(c.family != "3d" for c in cases if type(c.model).__name__ == "ImageCenterline")


def test_gated_scoring_follows_the_issue():
    # a pair 20 mm apart is a miss plus a spurious estimate, not a match
    assert gated_match([50.0], [70.0]) == []
    # the assignment keeps the most pairs inside the gate
    assert sorted(gated_match([10.0, 30.0], [24.0, 40.0])) == [(0, 0), (1, 1)]
    sc = score_gated([50.0, 100.0], [100.0, 40.0], [52.0, 130.0], [110.0, 30.0],
                     np.array([[90.0, 120.0], [20.0, 40.0]]))
    assert sc.n_matched == 1 and sc.spurious == 1 and not sc.count_right
    assert sc.relative_error.tolist() == pytest.approx([0.1, 1.0])
    ok = score_gated([50.0], [100.0], [51.0], [95.0], np.array([[80.0, 99.0]]))
    assert ok.count_right and ok.covered[0] == 0.0
    pooled = pool_gated([sc, ok])
    assert pooled["count_right"] == 0.5 and pooled["spurious_per_frame"] == 0.5
    assert pooled["relative_min"] == pytest.approx((0.1 + 0.05) / 2)
    assert pooled["relative_all"] == pytest.approx((0.1 + 1.0 + 0.05) / 3)
    assert pooled["coverage"] == pytest.approx(0.5)
    assert pooled["position_mm"] == pytest.approx(1.5)
    assert pooled["width_min"] == pytest.approx(np.median([0.3, 0.19]))


def test_gated_match_matches_as_many_near_pairs_as_possible():
    from rodforce.solver.evaluation.scoring import gated_match

    pairs = gated_match(np.array([71.1, 116.5, 130.9]), np.array([53.5, 77.2, 135.0]))
    assert len(pairs) == 2 and (0, 1) in pairs and (2, 2) in pairs
