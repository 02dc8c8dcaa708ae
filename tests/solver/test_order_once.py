"""The point-order check once per stream or sequence (issue 23, item 2).

With known positions, a single frame whose fit is above the noise level is also fitted
read the other way round (``input_checks.orient``); the frames of a stream or sequence
settle the order once (``OrderMemory``), so that later frames that fit as well as the
recent ones skip that fit, while a frame that comes the wrong way round is still
caught. These tests count the other order's fits, and compare the warnings with those
of the frames solved alone.
"""

from __future__ import annotations

import numpy as np
import pytest

import rodforce
from rodforce.solver.evaluation.sequences import make_sequences
from rodforce.solver.methods.input_checks import ORDER_MEMORY_FRAMES, OrderMemory

N_FRAMES = 10


@pytest.fixture(scope="module")
def stream():
    """A 10-frame ``held_pushed`` sequence under a 0.2 mm correlated error (a
    segmentation's bias): every frame's known fit is above the noise level, so a frame
    alone is always checked against the other order."""
    seq = make_sequences(7, 1, "held_pushed", n_frames=N_FRAMES)[0]
    points = seq.noisy_frames(np.random.default_rng(0), noise="smooth", sigma_mm=0.2)
    settings = dict(known_positions_mm=seq.frames[-1].true_s_mm.tolist(),
                    friction={"coefficient": 0.3, "sliding": seq.sliding}, method="known")
    return seq.ei_table, points, settings


def _order_warnings(result) -> list[str]:
    return [w for w in result.warnings if w.startswith("centerline.order")]


def test_frames_alone_are_each_checked(stream, other_fits):
    ei, points, settings = stream
    for p in points:
        rodforce.estimate(p, ei, **settings)
    assert other_fits[0] == N_FRAMES  # so the counts below measure a saving


@pytest.mark.parametrize("order", ["tip_to_base", "auto"])
def test_a_tracker_checks_the_order_once(stream, other_fits, order):
    ei, points, settings = stream
    tracker = rodforce.Tracker(ei, order=order, **settings)
    results = [tracker.push(p) for p in points]
    assert other_fits[0] == 1
    assert tracker._runner.order.full_checks == 1
    for r, p in zip(results, points, strict=True):
        alone = rodforce.estimate(p, ei, order=order, **settings)
        assert _order_warnings(r) == _order_warnings(alone) == []
        assert r.point_order == alone.point_order == "tip_to_base"
        np.testing.assert_allclose([f.magnitude_mN for f in r.forces],
                                   [f.magnitude_mN for f in alone.forces], rtol=1e-9)


def test_a_recording_checks_the_order_once(stream, other_fits):
    ei, points, settings = stream
    rec = rodforce.track(points, ei, **settings)
    assert other_fits[0] == 1
    assert all(not _order_warnings(r) for r in rec.frames)


def test_a_stream_sent_the_wrong_way_round_is_warned_on_every_frame(stream, other_fits):
    ei, points, settings = stream
    tracker = rodforce.Tracker(ei, **settings)
    for p in points:
        r = tracker.push(p[::-1])
        alone = rodforce.estimate(p[::-1], ei, **settings)
        assert _order_warnings(r) == _order_warnings(alone)
        assert len(_order_warnings(r)) == 1
        assert "as requested, but the known positions fit" in _order_warnings(r)[0]


def test_a_stream_that_turns_round_midway_is_caught_on_the_frame_it_turns(stream,
                                                                          other_fits):
    ei, points, settings = stream
    tracker = rodforce.Tracker(ei, **settings)
    turn = 5
    warned = []
    for i, p in enumerate(points):
        warned.append(bool(_order_warnings(tracker.push(p if i < turn else p[::-1]))))
    assert warned == [False] * turn + [True] * (N_FRAMES - turn)
    # the first frame, then every turned frame (a wrong order unsettles the memory)
    assert other_fits[0] == 1 + (N_FRAMES - turn)


def test_auto_keeps_a_reversed_stream_reversed_with_one_check(stream, other_fits):
    ei, points, settings = stream
    tracker = rodforce.Tracker(ei, order="auto", **settings)
    results = [tracker.push(p[::-1]) for p in points]
    assert other_fits[0] == 1
    for r, p in zip(results, points, strict=True):
        assert r.point_order == "base_to_tip" and r.point_order_source == "data"
        (note,) = _order_warnings(r)
        assert note.startswith("centerline.order: the points were read base to tip")
        alone = rodforce.estimate(p, ei, **settings)  # the right order, alone
        np.testing.assert_allclose([f.magnitude_mN for f in r.forces],
                                   [f.magnitude_mN for f in alone.forces], rtol=1e-6)
    assert "on an earlier frame of this sequence" in _order_warnings(results[-1])[0]
    assert "on an earlier frame" not in _order_warnings(results[0])[0]


def test_auto_turns_back_when_a_reversed_stream_comes_the_right_way(stream, other_fits):
    ei, points, settings = stream
    tracker = rodforce.Tracker(ei, order="auto", **settings)
    orders = [tracker.push(p[::-1] if i < 3 else p).point_order
              for i, p in enumerate(points)]
    assert orders == ["base_to_tip"] * 3 + ["tip_to_base"] * (N_FRAMES - 3)
    assert other_fits[0] == 2  # the first frame and the one that turned


def test_no_other_fit_at_the_noise_level(other_fits):
    seq = make_sequences(7, 1, "held_pushed", n_frames=4)[0]
    points = seq.noisy_frames(np.random.default_rng(0), sigma_mm=0.1)
    tracker = rodforce.Tracker(seq.ei_table, known_positions_mm=seq.frames[-1].true_s_mm
                               .tolist(), method="known")
    for p in points:
        assert not _order_warnings(tracker.push(p))
    assert other_fits[0] == 0
    assert tracker._runner.order.order == "tip_to_base"  # settled all the same


def test_the_memory_rule():
    m = OrderMemory()
    assert not m.trusts("tip_to_base", 1.0)  # unsettled: check
    m.settle("tip_to_base", False, 1.0)
    assert m.trusts("tip_to_base", 1.5) and not m.trusts("tip_to_base", 1.51)
    assert not m.trusts("auto", 1.0)  # settled under another setting
    for _ in range(ORDER_MEMORY_FRAMES):
        m.settle("tip_to_base", False, 2.0)
    assert m.recent_rms_mm == [2.0] * ORDER_MEMORY_FRAMES  # the last frames only
    assert m.trusts("tip_to_base", 3.0)
    m.settle("auto", True, 1.0, why="because")
    assert (m.order, m.reversed, m.recent_rms_mm, m.why) == ("auto", True, [1.0], "because")
    m.settle("auto", True, 1.2)
    assert m.why == "because" and m.recent_rms_mm == [1.0, 1.2]
    m.forget()
    assert m.order is None and not m.trusts("auto", 1.0)
