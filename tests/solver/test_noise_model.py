"""The centerline error model: its reduced-rank kernels, whitening, REML, and GLS fits
under it on frames of the nonlinear simulator."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rodforce.errors import InputError
from rodforce.solver.evaluation.errors import GaussianConvolved
from rodforce.solver.evaluation.runs import problem_from_case
from rodforce.solver.evaluation.synthetic import make_case
from rodforce.solver.methods.estimate import estimate
from rodforce.solver.model.noise_model import (
    LR_THRESHOLD,
    SineBasis,
    Whitening,
    estimate_noise,
    whitening,
)
from rodforce.solver.problem import NoiseModel

S = np.linspace(0.0, 200.0, 532)


def _kernel(kernel: str, ell: float) -> np.ndarray:
    tau = np.abs(S[:, None] - S[None, :])
    if kernel == "squared_exponential":
        return np.exp(-0.5 * (tau / ell) ** 2)
    x = np.sqrt(5.0) * tau / ell
    return (1 + x + x * x / 3) * np.exp(-x)


@pytest.mark.parametrize("kernel,ell,tol", [("squared_exponential", 42.4, 0.02),
                                            ("squared_exponential", 5.0, 0.01),
                                            ("matern52", 10.0, 0.01)])
def test_reduced_rank_kernel_matches_the_kernel(kernel, ell, tol):
    basis = SineBasis(S)
    C, d2 = basis.factor(kernel, ell)
    U = basis.phi[:, : C.shape[0]] @ C
    assert np.abs(U.T @ U - np.eye(U.shape[1])).max() < 1e-6
    assert np.abs((U * d2) @ U.T - _kernel(kernel, ell)).max() < tol


def test_whitening_makes_the_modelled_covariance_white():
    noise = NoiseModel("squared_exponential", 0.02, 0.1, 30.0)
    wh = whitening(noise, S, 1)
    assert isinstance(wh, Whitening)
    basis = SineBasis(S)
    C, d2 = basis.factor("squared_exponential", 30.0)
    U = basis.phi[:, : C.shape[0]] @ C
    cov = 0.02**2 * np.eye(len(S)) + 0.1**2 * (U * d2) @ U.T
    white = wh.apply(wh.apply(cov).T)  # W Σ Wᵀ
    assert np.abs(white - 0.02**2 * np.eye(len(S))).max() < 1e-9
    assert whitening(NoiseModel("white", 0.1), S, 2) is None


def _line_effects(d: int) -> np.ndarray:
    X = np.zeros((len(S) * d, 2 * d))
    for c in range(d):
        X[c::d, c] = 1.0
        X[c::d, d + c] = S
    return X


def test_reml_tells_white_from_correlated_error():
    rng = np.random.default_rng(3)
    X = _line_effects(2)
    white, _ = estimate_noise(0.1 * rng.standard_normal((len(S), 2)), X, S)
    assert white.kernel == "white" and abs(white.white_mm - 0.1) < 0.01
    e = np.linalg.cholesky(_kernel("squared_exponential", 42.4) + 1e-9 * np.eye(len(S)))
    corr = 0.1 * e @ rng.standard_normal((len(S), 2)) + 0.02 * rng.standard_normal((len(S), 2))
    got, _ = estimate_noise(corr, X, S)
    assert got.correlated and got.lr_statistic > LR_THRESHOLD
    assert abs(got.white_mm - 0.02) < 0.004
    assert 15.0 < got.correlation_length_mm < 120.0


@pytest.mark.parametrize("em,field", [
    ({"kernel": "cauchy", "white_mm": 0.1}, "centerline.error_model.kernel"),
    ({"kernel": "matern32", "white_mm": 0.1, "correlated_mm": 0.1},
     "centerline.error_model.correlation_length_mm"),
    ({"kernel": "white"}, "centerline.error_model"),
    ({"kernel": "white", "white_mm": 0.1, "rms": 1}, "centerline.error_model"),
])
def test_a_bad_stated_model_names_its_field(em, field):
    case = make_case(np.random.default_rng(1), family="planar")
    prob = replace(problem_from_case(case, case.points_mm, method="global"), error_model=em)
    with pytest.raises(InputError) as exc:
        prob.validate()
    assert exc.value.field == field


def _smooth_error_frame(seed: int):
    case = make_case(np.random.default_rng(22500 + seed), family="planar")
    err = GaussianConvolved(0.1, 30.0, white_mm=0.02)
    pts = err.draw(case.points_mm, case.sim.s_mm, np.random.default_rng(seed))
    return case, pts


def test_the_stated_model_removes_the_forces_a_smooth_error_fakes():
    """Nonlinear simulator frames under 0.1 mm RMS smooth error (Gaussian σ 30 mm, every
    coordinate) + 0.02 mm white: white noise assumed, the search fits the error with
    extra forces; under the stated model each true force is found once, within 5 mm."""
    stated = {"kernel": "squared_exponential", "white_mm": 0.02, "correlated_mm": 0.1,
              "correlation_length_mm": float(np.sqrt(2) * 30.0)}
    extra_white = 0
    for seed in (1, 2, 3):
        case, pts = _smooth_error_frame(seed)
        prob = problem_from_case(case, pts, method="global")
        white = estimate(prob)
        gls = estimate(replace(prob, error_model=stated))
        extra_white += len(white.forces) - len(case.true_s_mm)
        got = np.sort([f.s_mm for f in gls.forces])
        assert len(got) == len(case.true_s_mm), (got, case.true_s_mm)
        assert np.abs(got - np.sort(case.true_s_mm)).max() < 5.0
        em = gls.to_dict()["fit"]["error_model"]
        assert em["source"] == "request" and em["kernel"] == "squared_exponential"
        assert white.to_dict()["fit"]["error_model"]["source"] == "points"
    assert extra_white >= 2


@pytest.mark.slow
def test_a_recording_pooled_estimate_finds_the_smooth_error_and_then_the_forces():
    """Eight simulator frames with a fresh 0.1 mm RMS smooth error each: per frame the
    white-noise search fits it with extra forces; the pooled REML estimate over the
    frames finds a correlated model near the truth, and stated on the frames it gives
    the count right on at least seven of them."""
    import rodforce

    frames = [_smooth_error_frame(seed) for seed in range(10, 18)]
    model = rodforce.estimate_error_model([pts for _, pts in frames], 600.0,
                                          method="global")
    assert model["source"] == "estimated" and model["kernel"] != "white"
    assert 0.014 < model["white_mm"] < 0.026
    assert 0.04 < model["correlated_mm"] < 0.2
    assert 20.0 < model["correlation_length_mm"] < 240.0
    right = 0
    for case, pts in frames:
        res = rodforce.estimate(pts, 600.0, method="global", error_model=model,
                                friction={"coefficient": case.mu})
        got = np.sort([f.s_mm for f in res.forces])
        right += len(got) == len(case.true_s_mm) and bool(
            np.all(np.abs(got - np.sort(case.true_s_mm)) < 15.0))
    assert right >= 7


def test_a_recording_of_white_noise_keeps_white_noise():
    import rodforce

    rng = np.random.default_rng(5)
    frames = []
    for seed in (30, 31, 32):
        case = make_case(np.random.default_rng(22500 + seed), family="planar")
        frames.append(case.points_mm + rng.normal(0.0, 0.1, case.points_mm.shape))
    model = rodforce.estimate_error_model(frames, 600.0, method="global")
    assert model["kernel"] == "white" and abs(model["white_mm"] - 0.1) < 0.015


def test_a_pooled_estimate_reaches_the_likelihood_of_the_true_error_model():
    """σ_c and ℓ trade along a ridge of the likelihood: refined one at a time from the
    grid, they stopped short of it (ℓ 35 mm, σ_c 0.08 mm for this 42 mm, 0.1 mm error,
    −2 log L 13 above the true model's); jointly, the estimate is at least as likely as
    the truth, as a maximum of the (restricted) likelihood must be."""
    from rodforce.solver.model.noise_pool import FrameEvidence, pooled_noise

    rng = np.random.default_rng(7)
    chol = np.linalg.cholesky(_kernel("squared_exponential", 42.4) + 1e-9 * np.eye(len(S)))
    X = _line_effects(2)
    frames = []
    for _ in range(12):
        e = 0.1 * chol @ rng.standard_normal((len(S), 2)) + 0.02 * rng.standard_normal(
            (len(S), 2))
        frames.append(FrameEvidence(e, np.zeros((2 * len(S), 0)), X, S, None))
    got = pooled_noise(frames)
    assert got.kernel == "squared_exponential" and got.source == "estimated"

    def m2logl(ell: float, sc: float, sw: float) -> float:
        return sum(f.reml_at("squared_exponential", ell, (sc / sw) ** 2) for f in frames)

    assert (m2logl(got.correlation_length_mm, got.correlated_mm, got.white_mm)
            <= m2logl(42.4, 0.1, 0.02) + 0.5)
    assert abs(got.correlated_mm - 0.1) < 0.02 and abs(got.correlation_length_mm - 42.4) < 8
    assert abs(got.white_mm - 0.02) < 0.002
