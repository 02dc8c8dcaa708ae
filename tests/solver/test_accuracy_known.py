"""Accuracy of the ``known`` method against the independent nonlinear simulator.

Ranges of the seed paper: 200 mm, 532 nodes, EI 600 N·mm² and a soft tip,
1–3 forces of 8–577 mN normal at 0–139 mm from the tip, μ ≤ 0.3, bends up to 60°.
"""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.solver.evaluation.runs import run_case
from rodforce.solver.evaluation.scoring import Summary

FAMILIES = ["planar", "3d", "soft_tip", "three_forces"]
N_FRAMES = 12


def _summary(cases, family, sigma, anchor, seed=11) -> Summary:
    summ = Summary()
    rng = np.random.default_rng(seed)
    for case in cases(101, N_FRAMES, family):
        pts = case.noisy_points(sigma, rng) if sigma > 0 else case.sim.points_mm
        _, score = run_case(case, pts, method="known", anchor=anchor)
        summ.add(score)
    return summ


@pytest.mark.parametrize("anchor", ["free", "known"])
@pytest.mark.parametrize("family", FAMILIES)
def test_noise_free_within_one_percent(cases, family, anchor) -> None:
    summ = _summary(cases, family, 0.0, anchor)
    rel = summ.mean_relative_pct()
    print(f"{family}/{anchor} noise-free: mean relative error {rel:.3f} %")
    assert rel <= 1.0


@pytest.mark.parametrize("anchor", ["free", "known"])
@pytest.mark.parametrize("family", FAMILIES)
def test_noisy_within_paper_targets(cases, family, anchor) -> None:
    summ = _summary(cases, family, 0.1, anchor)
    big = summ.mean_relative_pct(min_mN=50.0)
    mag = summ.mean_magnitude_error()
    print(f"{family}/{anchor} 0.1 mm: rel >= 50 mN {big:.2f} %, all {summ.mean_relative_pct():.2f}"
          f" %, |F| error {mag:.2f} mN")
    assert big <= 5.0
    assert mag <= 10.0


def test_preshaped_noise_free(cases) -> None:
    summ = _summary(cases, "preshaped", 0.0, "free")
    assert summ.mean_relative_pct() <= 1.0


@pytest.mark.slow
def test_confidence_interval_coverage(cases) -> None:
    """Over >= 200 noisy frames the 95 % interval covers the true magnitude 85–99 % of the time."""
    rng = np.random.default_rng(5)
    hits, total = 0, 0
    for case in cases(202, 25, "planar"):
        true_mag = np.linalg.norm(case.true_forces_mN, axis=1)
        for _ in range(8):
            res, _ = run_case(case, case.noisy_points(0.1, rng), method="known")
            est = np.array([f.magnitude_mN for f in res.forces])
            ci = np.array([f.ci95_mN for f in res.forces])
            hits += int(np.sum(np.abs(est - true_mag) <= ci))
            total += len(ci)
    coverage = hits / total
    print(f"ci95 coverage {100 * coverage:.1f} % over {total} forces")
    assert total >= 200
    assert 0.85 <= coverage <= 0.99


@pytest.mark.slow
def test_coverage_holds_under_smooth_segmentation_error(cases) -> None:
    """A smooth 0.1 mm error (correlated along the wire) is what white-noise intervals
    miss; the correlation-corrected intervals still cover >= 85 % (all five families)."""
    hits, total = 0, 0
    for fam in ("planar", "3d", "soft_tip", "three_forces", "preshaped"):
        rng = np.random.default_rng(17)
        for case in cases(404, 10, fam):
            res, _ = run_case(case, case.correlated_noisy_points(0.1, rng), method="known")
            order = np.argsort(case.true_s_mm)
            true_mag = np.linalg.norm(case.true_forces_mN[order], axis=1)
            for f, m in zip(res.forces, true_mag, strict=True):
                hits += int(f.ci95_range_mN[0] <= m <= f.ci95_range_mN[1])
                total += 1
    coverage = hits / total
    print(f"smooth-error ci95 coverage {100 * coverage:.1f} % over {total} forces")
    assert total >= 80
    assert coverage >= 0.85


def test_correlation_factor_sees_correlated_residuals_only() -> None:
    from rodforce.solver.uncertainty.intervals import correlation_factor

    rng = np.random.default_rng(1)
    n, d = 500, 2
    s = np.linspace(0.0, 200.0, n)
    A = np.zeros((n * d, d))
    A[0::2, 0] = np.sin(s / 60.0)  # smooth columns, as a force's are
    A[1::2, 1] = np.cos(s / 45.0)
    H = A.T @ A
    x = np.array([50.0, -20.0])
    white = [correlation_factor(A, rng.normal(0, 0.1, n * d), H, x, n, d, 0.4)
             for _ in range(20)]
    smooth = np.repeat(0.1 * np.sin(2 * np.pi * s / 40.0 + 1.0), d)
    smooth += rng.normal(0, 0.02, n * d)
    assert np.median(white) < 1.3
    assert correlation_factor(A, smooth, H, x, n, d, 0.4) > 3.0
    assert correlation_factor(A, np.zeros(n * d), H, x, n, d, 0.4) == 1.0


def test_friction_holds_in_result(cases) -> None:
    rng = np.random.default_rng(3)
    for case in cases(101, N_FRAMES, "planar"):
        res, _ = run_case(case, case.noisy_points(0.25, rng), method="known")
        for f in res.forces:
            assert abs(f.tangential_mN) <= case.mu * abs(f.normal_mN) + 1e-6
        assert res.constraint_violation["friction"] <= 1e-6


def test_poor_fit_is_flagged_only_when_the_residual_exceeds_the_noise(cases) -> None:
    """White noise never raises the poor-fit warning; a smooth segmentation error of the
    same size (which no contact set explains) mostly does."""
    rng = np.random.default_rng(0)
    white = corr = 0
    frames = cases(101, N_FRAMES, "planar")
    for case in frames:
        res, _ = run_case(case, case.noisy_points(0.1, rng), method="known")
        white += any(w.startswith("fit:") for w in res.warnings)
        res, _ = run_case(case, case.correlated_noisy_points(0.1, rng), method="known")
        corr += any(w.startswith("fit:") for w in res.warnings)
    assert white == 0
    assert corr >= len(frames) // 2
