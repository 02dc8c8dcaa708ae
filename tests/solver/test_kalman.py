"""The Kalman/RTS baseline over single-frame detections (synthetic detections, no solver)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from rodforce.solver.evaluation.kalman import (
    Z95,
    KalmanParams,
    grid_params,
    objective,
    score_all_frames,
    smooth_sequence,
    track_detections,
)

FPS = 15.0


def _det(s: float, f, sig_s: float = 1.0, sig_f: float = 5.0) -> dict:
    """A detection as ``/v1/estimate`` gives it, its 95 % intervals ±1.96 σ."""
    f = np.asarray(f, dtype=float)
    m = float(np.linalg.norm(f))
    return {"s_mm": float(s), "force_mN": f.tolist(), "magnitude_mN": m,
            "ci95_range_mN": [m - Z95 * sig_f, m + Z95 * sig_f],
            "s_ci95_range_mm": [s - Z95 * sig_s, s + Z95 * sig_s]}


def _times(n: int) -> np.ndarray:
    return np.arange(n) / FPS


def test_smoother_recovers_a_constant_velocity_track_better_than_the_detections():
    rng = np.random.default_rng(0)
    n, sig_s, sig_f = 30, 1.0, 5.0
    s_true = 40.0 + 1.0 * np.arange(n)                        # 1 mm a frame: 15 mm/s
    f_true = np.tile([120.0, -40.0], (n, 1))
    raw_s = s_true + rng.normal(0, sig_s, n)
    raw_f = f_true + rng.normal(0, sig_f, (n, 2))
    frames = [[_det(s, f, sig_s, sig_f)] for s, f in zip(raw_s, raw_f, strict=True)]
    p = KalmanParams(accel_psd_mm2_s3=1.0, force_psd_mN2_s=10.0, min_hits=1)
    out = smooth_sequence(frames, _times(n), p)
    assert all(len(fr) == 1 for fr in out)
    assert {fr[0]["track_id"] for fr in out} == {0}
    est_s = np.array([fr[0]["s_mm"] for fr in out])
    est_m = np.array([fr[0]["magnitude_mN"] for fr in out])
    m_true = np.linalg.norm(f_true, axis=1)
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    assert rms(est_s - s_true) < 0.5 * rms(raw_s - s_true)
    assert rms(est_m - m_true) < 0.5 * rms(np.linalg.norm(raw_f, axis=1) - m_true)
    assert np.median([fr[0]["velocity_mm_s"] for fr in out]) == pytest.approx(15.0, abs=2.0)
    # the intervals are the smoother's and cover the truth
    lo, hi = np.array([fr[0]["s_ci95_range_mm"] for fr in out]).T
    assert np.all(hi - lo < 2 * Z95 * sig_s)
    assert np.mean((lo <= s_true) & (s_true <= hi)) >= 0.8


def test_association_keeps_two_separated_tracks_apart():
    rng = np.random.default_rng(1)
    n = 12
    frames = []
    for k in range(n):  # two contacts 15 mm apart, the list order shuffled
        dets = [_det(30.0 + rng.normal(0, 1.0), [80.0, 10.0]),
                _det(45.0 + 0.5 * k + rng.normal(0, 1.0), [-50.0, 5.0])]
        frames.append(dets[::-1] if k % 2 else dets)
    tracks = track_detections(frames, _times(n), KalmanParams(min_hits=1))
    assert len(tracks) == 2 and all(tr.hits == n for tr in tracks)
    out = smooth_sequence(frames, _times(n), KalmanParams(min_hits=1))
    ids = {0: set(), 1: set()}
    for fr in out:
        assert len(fr) == 2
        for f in fr:  # each track's forces stay on their side
            ids[f["track_id"]].add(f["s_mm"] < 37.5)
    assert ids[0] != ids[1] and all(len(v) == 1 for v in ids.values())


@pytest.mark.parametrize(("jump_mm", "n_tracks"), [(6.0, 1), (10.0, 2)])
def test_association_respects_the_gate(jump_mm, n_tracks):
    """A still contact that jumps by ``jump_mm`` after frame 5: within the 8 mm gate it
    stays the same track, beyond it a new one starts (and the old one ends)."""
    n = 12
    frames = [[_det(50.0 + (jump_mm if k >= 6 else 0.0), [100.0, 0.0], sig_s=0.3)]
              for k in range(n)]
    p = KalmanParams(accel_psd_mm2_s3=1.0, min_hits=1, gate_mm=8.0)
    tracks = track_detections(frames, _times(n), p)
    assert len(tracks) == n_tracks
    assert sum(tr.hits for tr in tracks) == n
    if n_tracks == 2:
        assert [tr.first for tr in tracks] == [0, 6]
        assert len(tracks[0].x) == 6  # ended, its trailing misses cut off


def test_a_missed_frame_keeps_the_track_and_is_filled():
    n = 10
    frames = [[_det(60.0 + 0.5 * k, [0.0, 90.0 + 2.0 * k], sig_s=0.5)] for k in range(n)]
    frames[4] = []
    frames[7] = None  # a frame that could not be solved: no detection either
    p = KalmanParams(accel_psd_mm2_s3=1.0, force_psd_mN2_s=100.0, min_hits=1)
    tracks = track_detections(frames, _times(n), p)
    assert len(tracks) == 1 and tracks[0].hits == n - 2
    out = smooth_sequence(frames, _times(n), p)
    assert all(len(fr) == 1 and fr[0]["track_id"] == 0 for fr in out)
    assert not out[4][0]["detected"] and out[5][0]["detected"]
    assert out[4][0]["s_mm"] == pytest.approx(62.0, abs=0.5)
    assert out[4][0]["magnitude_mN"] == pytest.approx(98.0, abs=5.0)
    # with no miss allowed the gap splits it into two tracks
    assert len(track_detections(frames, _times(n), KalmanParams(max_misses=0))) == 3


def test_misses_beyond_the_limit_end_the_track_and_min_hits_drops_short_ones():
    n = 10
    frames: list[list[dict]] = [[_det(70.0, [50.0, 50.0])] for _ in range(n)]
    for k in (3, 4, 5):
        frames[k] = []
    frames[8].append(_det(20.0, [30.0, 0.0]))  # one spurious detection
    tracks = track_detections(frames, _times(n), KalmanParams(max_misses=2, min_hits=1))
    assert [(tr.first, tr.hits) for tr in tracks] == [(0, 3), (6, 4), (8, 1)]
    out = smooth_sequence(frames, _times(n), KalmanParams(max_misses=2, min_hits=2))
    assert [len(fr) for fr in out] == [1, 1, 1, 0, 0, 0, 1, 1, 1, 1]
    assert [fr[0]["track_id"] for fr in out if fr] == [0, 0, 0, 1, 1, 1, 1]


def test_3d_forces_and_a_detection_without_intervals():
    n = 5
    frames = [[{"s_mm": 80.0, "force_mN": [10.0, 60.0, -80.0], "ci95_range_mN": None,
                "s_ci95_range_mm": None}] for _ in range(n)]
    out = smooth_sequence(frames, _times(n), KalmanParams(min_hits=1))
    assert all(len(fr[0]["force_mN"]) == 3 for fr in out)
    assert out[2][0]["magnitude_mN"] == pytest.approx(float(np.linalg.norm([10, 60, -80])))
    lo, hi = out[2][0]["ci95_range_mN"]
    assert 0.0 <= lo < hi


def test_grid_and_objective():
    grid = grid_params({"accel_psd_mm2_s3": (1.0, 10.0), "force_psd_mN2_s": (5.0,),
                        "min_hits": (1, 2)})
    assert len(grid) == 4 and {g.min_hits for g in grid} == {1, 2}
    assert objective({"position_mm": 1.5, "rel_ge50_%": 3.0, "count_right_%": 90.0}) \
        == pytest.approx(5.5)


def test_score_all_frames_counts_missed_and_spurious_forces():
    truth = [SimpleNamespace(frames=[
        SimpleNamespace(true_s_mm=np.array([20.0, 60.0]),
                        true_forces_mN=np.array([[100.0, 0.0], [0.0, 50.0]])),
        SimpleNamespace(true_s_mm=np.array([20.0]), true_forces_mN=np.array([[100.0, 0.0]])),
    ])]
    replies = [[{"forces": [{"s_mm": 22.0, "magnitude_mN": 110.0},      # 10 %, 2 mm
                            {"s_mm": 80.0, "magnitude_mN": 50.0}]},      # 20 mm off: spurious
                {"forces": [{"s_mm": 20.0, "magnitude_mN": 100.0}]}]]
    a = score_all_frames(truth, replies)
    assert a["count_right_%"] == pytest.approx(50.0)
    assert a["position_mm"] == pytest.approx(1.0)
    assert a["rel_ge50_%"] == pytest.approx(100.0 * (0.1 + 1.0 + 0.0) / 3)
    assert a["spurious_per_frame"] == pytest.approx(0.5)


def test_score_all_frames_matches_as_many_pairs_within_the_gate_as_possible():
    truth = [SimpleNamespace(frames=[SimpleNamespace(
        true_s_mm=np.array([71.1, 116.5, 130.9]), true_forces_mN=np.full((3, 2), 60.0))])]
    replies = [[{"forces": [{"s_mm": s, "magnitude_mN": 60.0 * np.sqrt(2)}
                            for s in (53.5, 77.2, 135.0)]}]]
    a = score_all_frames(truth, replies)
    assert a["spurious_per_frame"] == pytest.approx(1.0)  # 77.2 and 135.0 matched
    assert a["position_mm"] == pytest.approx((6.1 + 4.1) / 2)
