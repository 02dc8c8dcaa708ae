"""Tests of the synthetic sequence generator: scenarios, truth, noise, requests."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rodforce.solver.evaluation.sequences import (
    SCENARIOS,
    Sequence,
    make_sequence,
    make_sequences,
)
from rodforce.solver.evaluation.synthetic import bend_angle_deg, self_contact

N_FRAMES = 6
_CACHE: dict[str, Sequence] = {}


@pytest.fixture(scope="module")
def seq():
    """``seq(scenario)``: one 6-frame sequence per scenario, built once per module."""

    def get(scenario: str) -> Sequence:
        if scenario not in _CACHE:
            rng = np.random.default_rng(100 + SCENARIOS.index(scenario))
            _CACHE[scenario] = make_sequence(scenario, rng, n_frames=N_FRAMES)
        return _CACHE[scenario]

    return get


def _check_valid(q: Sequence, n_frames: int) -> None:
    dim = 3 if q.scenario == "3d" else 2
    assert q.dim == dim and len(q.frames) == n_frames and q.fps == 15.0
    assert q.sliding in ("inserting", "retracting")
    sign = 1.0 if q.sliding == "inserting" else -1.0
    for i, f in enumerate(q.frames):
        assert f.index == i and f.t_s == pytest.approx(i / 15.0)
        assert f.sim.converged and f.sim.points_mm.shape == (532, dim)
        k = len(f.true_s_mm)
        assert f.true_forces_mN.shape == (k, dim)
        assert f.true_normal_mN.shape == f.true_tangential_mN.shape == f.true_track.shape == (k,)
        assert np.all(np.diff(f.true_s_mm) >= 10.0 - 1e-9)
        assert np.all((f.true_s_mm >= 0.0) & (f.true_s_mm <= 139.0))
        assert len(set(f.true_track.tolist())) == k
        assert bend_angle_deg(f.sim.tangents) <= 60.0
        assert not self_contact(f.sim.points_mm, f.sim.s_mm)
        fn, ft = np.abs(f.true_normal_mN), f.true_tangential_mN
        assert np.all(fn > 0)
        assert np.all(np.abs(ft) <= q.mu * fn * (1 + 1e-9))
        assert np.all(sign * ft >= 0.0)
    # a track keeps its arclength between frames except when the wire moves
    s_by_track: dict[int, list[float]] = {}
    for f in q.frames:
        for tid, s in zip(f.true_track, f.true_s_mm, strict=True):
            s_by_track.setdefault(int(tid), []).append(float(s))
    if q.scenario not in ("advancing", "withdrawing"):
        assert all(np.ptp(v) == 0.0 for v in s_by_track.values())


def _by_track(q: Sequence, attr: str) -> dict[int, list[float]]:
    out: dict[int, list[float]] = {}
    for f in q.frames:
        for tid, v in zip(f.true_track, getattr(f, attr), strict=True):
            out.setdefault(int(tid), []).append(float(v))
    return out


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_each_scenario_builds_valid_frames(seq, scenario):
    _check_valid(seq(scenario), N_FRAMES)


@pytest.mark.parametrize("scenario, step, sliding", [("advancing", 1.0, "inserting"),
                                                     ("withdrawing", -1.0, "retracting")])
def test_moving_wire_shifts_contacts_one_mm_a_frame(seq, scenario, step, sliding):
    q = seq(scenario)
    assert q.sliding == sliding and 0.05 <= q.mu <= 0.3
    s = np.array([f.true_s_mm for f in q.frames])  # (F, K): the same contacts every frame
    assert s.shape[0] == N_FRAMES and 1 <= s.shape[1] <= 2
    assert np.allclose(np.diff(s, axis=0), step, atol=1e-12)
    ft = np.concatenate([f.true_tangential_mN for f in q.frames])
    fn = np.concatenate([np.abs(f.true_normal_mN) for f in q.frames])
    assert np.all(np.sign(ft) == step)
    assert np.all(np.abs(ft) >= 0.5 * q.mu * fn * (1 - 1e-9))  # u >= 0.5
    for v in _by_track(q, "true_normal_mN").values():  # roughly constant: +-10 %
        assert np.max(np.abs(v)) / np.min(np.abs(v)) <= 1.1 / 0.9 + 1e-6


def test_held_pushed_magnitudes_grow_linearly_to_about_double(seq):
    q = seq("held_pushed")
    for v in _by_track(q, "true_normal_mN").values():
        m = np.abs(v)
        assert len(m) == N_FRAMES and 1.8 - 1e-6 <= m[-1] / m[0] <= 2.2 + 1e-6
        assert np.allclose(np.diff(m, 2), 0.0, atol=1e-6 * m[-1])
        assert 20.0 - 1e-6 <= m[0] <= 300.0 + 1e-6


def test_appearing_changes_the_count_and_keeps_the_steady_id(seq):
    q = seq("appearing")
    counts = [len(f.true_s_mm) for f in q.frames]
    assert counts[0] == 1 and counts[-1] == 2
    assert counts == sorted(counts)  # absent first, then present
    assert 3 <= counts.index(2) <= N_FRAMES - 2
    steady = int(q.frames[0].true_track[0])
    assert all(steady in f.true_track for f in q.frames)
    mags = _by_track(q, "true_normal_mN")
    assert len(mags) == 2
    assert np.ptp(np.abs(mags[steady])) < 1e-6 and 50.0 - 1e-6 <= abs(mags[steady][0]) <= 300.0
    weak = np.abs(mags[1 - steady])
    assert weak[0] == pytest.approx(10.0, rel=1e-6) and 40.0 - 1e-6 <= weak[-1] <= 60.0 + 1e-6
    assert np.all(np.diff(weak) > 0)


def test_tip_liftoff_last_frames_lack_the_tip_contact(seq):
    q = seq("tip_liftoff")
    tip = [f for f in q.frames if len(f.true_s_mm) and f.true_s_mm[0] <= 3.0]
    assert tip and tip[0].index == 0 and q.frames[0].true_s_mm[0] <= 3.0
    assert len(tip) < N_FRAMES - 1  # at least the last two frames are without it
    for f in q.frames[len(tip):]:
        assert not np.any(f.true_s_mm <= 3.0)
    m = np.abs([f.true_normal_mN[0] for f in tip])
    assert np.all(np.diff(m) < 0)
    for f in q.frames:  # the optional steady contact stays at least 20 mm proximal
        assert np.all(f.true_s_mm[f.true_s_mm > 3.0] >= q.frames[0].true_s_mm[0] + 20.0)


def test_weak_third_has_one_weak_and_two_strong(seq):
    q = seq("weak_third")
    assert all(len(f.true_s_mm) == 3 for f in q.frames)
    first = np.abs(q.frames[0].true_normal_mN)
    assert np.sum(first <= 30.0 * 1.05 + 1e-6) == 1 and np.sum(first >= 60.0 * 0.95 - 1e-6) == 2


def test_close_pair_is_18_mm_apart_pushing_the_same_way(seq):
    q = seq("close_pair")
    for f in q.frames:
        assert len(f.true_s_mm) == 2
        assert f.true_s_mm[1] - f.true_s_mm[0] == pytest.approx(18.0, abs=1e-9)
        assert np.sign(f.true_normal_mN[0]) == np.sign(f.true_normal_mN[1])
        assert np.all((np.abs(f.true_normal_mN) >= 40.0 - 1e-6)
                      & (np.abs(f.true_normal_mN) <= 200.0 + 1e-6))


def test_soft_tip_table_and_3d_planes(seq):
    q = seq("soft_tip")
    assert q.ei_table == [(0.0, 120.0), (30.0, 120.0), (31.0, 600.0), (200.0, 600.0)]
    q3 = seq("3d")
    f0, f1 = q3.frames[0], q3.frames[-1]
    assert len(f0.true_s_mm) == 2
    assert np.allclose(np.abs(f1.true_normal_mN) / np.abs(f0.true_normal_mN), 1.5, rtol=1e-6)
    u = f0.true_forces_mN[:, 1:]  # the parts across the base tangent +x
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    assert abs(u[0, 0] * u[1, 1] - u[0, 1] * u[1, 0]) >= 0.4  # different planes


@pytest.mark.parametrize("noise", ["white", "smooth"])
def test_noise_is_fresh_per_frame(seq, noise):
    q = seq("close_pair")  # still: every frame has the same noise-free shape
    pts = q.noisy_frames(np.random.default_rng(5), noise=noise, sigma_mm=0.2)
    assert len(pts) == N_FRAMES and all(p.shape == (532, 2) for p in pts)
    err = [p - f.sim.points_mm for p, f in zip(pts, q.frames, strict=True)]
    assert not np.allclose(err[0], err[1])
    if noise == "white":
        assert np.std(np.concatenate(err)) == pytest.approx(0.2, rel=0.05)
    else:
        for e, f in zip(err, q.frames, strict=True):
            assert np.max(np.linalg.norm(e, axis=1)) == pytest.approx(0.2, rel=1e-9)
            assert np.max(np.abs(np.sum(e * f.sim.tangents, axis=1))) < 1e-12


def test_same_seed_same_sequence_other_seed_other():
    a, b = (make_sequences(7, 2, "held_pushed", n_frames=3) for _ in range(2))
    c = make_sequences(8, 2, "held_pushed", n_frames=3)
    for x, y in zip(a, b, strict=True):
        assert x.mu == y.mu and x.sliding == y.sliding
        for fx, fy in zip(x.frames, y.frames, strict=True):
            assert np.array_equal(fx.sim.points_mm, fy.sim.points_mm)
            assert np.array_equal(fx.true_normal_mN, fy.true_normal_mN)
    assert any(not np.array_equal(x.frames[0].true_s_mm, z.frames[0].true_s_mm)
               for x, z in zip(a, c, strict=True))


def test_bad_arguments_are_refused():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="scenario"):
        make_sequence("nope", rng)
    with pytest.raises(ValueError, match="n_frames"):
        make_sequence("held_pushed", rng, n_frames=1)


def test_to_request_is_json_with_the_sequence_shape(seq):
    q = seq("weak_third")
    pts = q.noisy_frames(np.random.default_rng(1), sigma_mm=0.1)
    req = json.loads(json.dumps(q.to_request(pts, tracking={"max_jump_mm": 3.0})))
    assert set(req) == {"instrument", "contacts", "friction", "method", "frames", "tracking"}
    assert req["instrument"]["bending_stiffness_Nmm2"] == [[0.0, 600.0], [200.0, 600.0]]
    assert req["contacts"] == {"max_forces": 3, "min_forces": 0, "min_spacing_mm": 10.0,
                               "search_range_mm": [0.0, 140.0]}
    assert req["friction"] == {"coefficient": 0.3, "sliding": q.sliding}
    assert req["method"] == "global" and req["tracking"] == {"max_jump_mm": 3.0}
    assert [fr["id"] for fr in req["frames"]] == [f"f{i:02d}" for i in range(N_FRAMES)]
    assert [fr["t_s"] for fr in req["frames"]] == pytest.approx(np.arange(N_FRAMES) / 15.0)
    fr = req["frames"][2]
    assert fr["centerline"]["order"] == "tip_to_base"
    assert np.array_equal(np.array(fr["centerline"]["points"]), pts[2])
    two = seq("close_pair")
    req2 = two.to_request([f.sim.points_mm for f in two.frames], method="convex")
    assert "tracking" not in req2 and req2["contacts"]["max_forces"] == 2
    assert req2["method"] == "convex"
    with pytest.raises(ValueError, match="centerlines"):
        q.to_request(pts[:-1])


def test_each_request_frame_is_a_valid_single_frame_request(seq):
    from rodforce.app import schemas

    q = seq("soft_tip")
    req = q.to_request(q.noisy_frames(np.random.default_rng(2)))
    common = {k: req[k] for k in ("instrument", "contacts", "friction", "method")}
    for fr in req["frames"][:2]:
        problem = schemas.EstimateRequest(**common, centerline=fr["centerline"]).to_problem()
        assert problem.points_mm.shape == (532, 2)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_full_length_sequences_are_valid(scenario):
    q = make_sequence(scenario, np.random.default_rng(2025), n_frames=12)
    _check_valid(q, 12)
    counts = [len(f.true_s_mm) for f in q.frames]
    if scenario == "tip_liftoff":
        tip_frames = [f.index for f in q.frames if np.any(f.true_s_mm <= 3.0)]
        assert tip_frames == list(range(len(tip_frames))) and 6 <= len(tip_frames) <= 8
    elif scenario == "appearing":
        assert 3 <= counts.index(2) <= 5
    else:
        assert len(set(counts)) == 1
