"""The sequence runner: one object for recordings and live sources, with answers that do
not depend on the order of solving, a deadline per frame, and bounded state."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rodforce.errors import InputError
from rodforce.solver.evaluation.sequences import make_sequences
from rodforce.solver.methods import sequence as sequence_mod
from rodforce.solver.methods.sequence import Tracking
from rodforce.solver.methods.sequence_runner import (
    MAX_WINDOW_STATE_BYTES,
    LinkInput,
    SequenceRunner,
    chunk_spans,
    plan_chunks,
)
from rodforce.solver.methods.tracks import TrackLinker
from rodforce.solver.model.grid import grid_for_problem
from tests.helpers import problem_of_request, without_timing


def _problems(seq, seed=0, **kw):
    req = seq.to_request(seq.noisy_frames(np.random.default_rng(seed)), **kw)
    return [problem_of_request(req, i) for i in range(len(req["frames"]))]


def _numbers(obj, path="") -> dict[str, object]:
    """Every leaf of a reply by its path."""
    if isinstance(obj, dict):
        return {k: v for key, val in obj.items() for k, v in _numbers(val, f"{path}.{key}").items()}
    if isinstance(obj, list):
        return {k: v for i, val in enumerate(obj) for k, v in _numbers(val, f"{path}[{i}]").items()}
    return {path: obj}


def assert_same_replies(a: list, b: list, tol: float = 1e-9) -> None:
    """Two lists of results equal leaf by leaf, numbers to ``tol`` (relative)."""
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        na, nb = (_numbers(without_timing(r.to_dict())) for r in (ra, rb))
        assert na.keys() == nb.keys()
        for k, va in na.items():
            vb = nb[k]
            if isinstance(va, float) and isinstance(vb, float):
                assert abs(va - vb) <= tol * max(1.0, abs(va), abs(vb)), (k, va, vb)
            else:
                assert va == vb, (k, va, vb)


@pytest.fixture(scope="module")
def three():
    """Three still contacts (one weak), 10 frames, 0.1 mm white noise: the three-force
    window search with its coordinate descent."""
    seq = make_sequences(3, 1, "weak_third", n_frames=10)[0]
    return seq, _problems(seq)


@pytest.fixture(scope="module")
def whole(three):
    runner = SequenceRunner(Tracking(window_frames=6))
    outs = runner.solve(three[1])
    ids = [[f.track_id for f in o.result.forces] for o in outs]
    return [o.result for o in outs], ids


def test_the_target_order_changes_no_answer(three, whole):
    _, problems = three
    order = list(np.random.default_rng(7).permutation(len(problems)))
    runner = SequenceRunner(Tracking(window_frames=6))
    outs = runner.solve(problems, order=order)
    assert_same_replies([o.result for o in outs], whole[0])
    assert [[f.track_id for f in o.result.forces] for o in outs] == whole[1]


def test_chunks_linked_once_equal_the_whole_run(three, whole):
    _, problems = three
    tracking = Tracking(window_frames=6)
    plan = plan_chunks(iter(problems), len(problems), tracking, chunk_frames=4, context=3)
    assert plan is not None and len(plan) == 3
    assert plan[0].lo == 0 and plan[-1].hi == len(problems)
    results, links = {}, {}
    for c in plan[::-1]:  # any order of chunks
        runner = SequenceRunner(tracking, grid_mm=c.grid, link_tracks=False)
        for o in runner.solve(problems[c.first:c.last], first_index=c.first,
                              keep=range(c.lo, c.hi), total=len(problems)):
            results[o.index], links[o.index] = o.result, o.link
    linker = TrackLinker(tracking.max_drift_mm_per_frame)
    ids = [links[i].link(linker, i) for i in range(len(problems))]
    for i, frame_ids in enumerate(ids):
        for f, tid in zip(results[i].forces, frame_ids, strict=True):
            f.track_id = tid
    assert_same_replies([results[i] for i in range(len(problems))], whole[0])
    assert ids == whole[1]
    assert not any("chunk edge" in w for r in results.values() for w in r.warnings)


def test_chunk_spans():
    assert chunk_spans(100, 8, 2000, 32) == [(0, 0, 100, 100)]
    assert chunk_spans(100, 8, 0, 32) == [(0, 0, 100, 100)]
    plan = chunk_spans(5000, 8, 2000, 32)
    assert plan == [(0, 0, 1666, 1674), (1634, 1666, 3333, 3341), (3301, 3333, 5000, 5000)]
    # the context before a chunk is at least the window
    assert chunk_spans(10, 8, 4, 2)[1] == (0, 3, 6, 10)


def test_only_pooled_centred_recordings_are_chunked(three):
    _, problems = three
    assert plan_chunks(iter(problems), 10, Tracking(window_frames=6, causal=True), 4, 3) \
        is None
    alone = [dataclasses.replace(p, method="convex") for p in problems]
    assert plan_chunks(iter(alone), 10, Tracking(window_frames=6), 4, 3) is None
    assert plan_chunks(iter(problems), 10, Tracking(window_frames=6), 20, 3) is None


def test_forces_and_their_window_placements_share_one_order(whole):
    for res in whole[0]:
        s = [f.s_mm for f in res.forces]
        assert s == sorted(s)


def test_a_frame_out_of_time_is_answered_alone_and_says_so(three):
    _, problems = three
    rushed = [dataclasses.replace(p, time_limit_ms=1e-3) for p in problems[:4]]
    outs = SequenceRunner(Tracking(window_frames=4)).solve(rushed)
    for o in outs:
        assert o.error is None
        fb = o.result.fallback
        assert fb is not None and fb["kind"] == "time_limit"
        assert fb["method"].startswith("sequence (this frame alone")
        assert o.result.certificate["window_frames"] == [o.index, o.index]
        assert len(o.result.forces) <= 2
        assert any("time_limit_ms" in w and "solved alone" in w for w in o.result.warnings)
        assert o.result.to_dict()["solver"]["fallback"] == fb
        assert all(f.track_id is not None for f in o.result.forces)


def test_no_fallback_within_the_limit(whole):
    assert all(r.fallback is None and r.method == "sequence" for r in whole[0])


def test_a_failing_search_falls_back_and_the_recording_goes_on(three, monkeypatch):
    _, problems = three

    def broken(*a, **k):
        raise KeyError("a bug in the window search")

    monkeypatch.setattr("rodforce.solver.methods.sequence_runner.decide", broken)
    outs = SequenceRunner(Tracking(window_frames=4)).solve(problems[:3])
    assert all(o.result is not None and o.result.fallback["kind"] == "failed" for o in outs)
    assert "KeyError" in outs[0].result.fallback["reason"]


def test_an_exception_in_the_fallback_is_that_frames_error(three, monkeypatch):
    _, problems = three

    def broken(*a, **k):
        raise KeyError("window")

    def estimate_broken(problem):
        if problem.points_mm is problems[1].points_mm:
            raise ZeroDivisionError("fallback")
        from rodforce.solver.methods.estimate import estimate

        return estimate(problem)

    monkeypatch.setattr("rodforce.solver.methods.sequence_runner.decide", broken)
    outs = SequenceRunner(Tracking(window_frames=3), estimate_broken).solve(problems[:3])
    assert isinstance(outs[1].error, ZeroDivisionError)
    assert outs[0].result is not None and outs[2].result is not None


def test_a_window_too_large_to_hold_is_refused_naming_the_setting(three):
    _, problems = three
    fine = [dataclasses.replace(p, contacts=dataclasses.replace(p.contacts,
                                                                 grid_spacing_mm=0.15))
            for p in problems[:2]]
    with pytest.raises(InputError) as exc:
        SequenceRunner(Tracking(window_frames=64)).solve(fine)
    assert exc.value.field == "tracking.window_frames"
    assert "MiB" in exc.value.problem
    with pytest.raises(InputError):
        SequenceRunner(Tracking(window_frames=64, causal=True)).solve(fine)
    out = SequenceRunner(Tracking(window_frames=64, causal=True)).push(fine[0])
    assert isinstance(out.error, InputError)
    # the limit is what a window of the largest size may hold
    M = len(grid_for_problem(fine[0]))
    assert 64 * 8 * (M**2 + (2 * M) ** 2) > MAX_WINDOW_STATE_BYTES


def test_a_recording_holds_at_most_two_windows_of_frames(three, monkeypatch):
    _, problems = three
    held: list[int] = []
    real = sequence_mod.decide

    def spy(frames, *a, **k):
        import gc

        from rodforce.solver.methods.sequence_frames import FrameData

        gc.collect()
        held.append(sum(1 for o in gc.get_objects() if isinstance(o, FrameData)))
        return real(frames, *a, **k)

    monkeypatch.setattr("rodforce.solver.methods.sequence_runner.decide", spy)
    SequenceRunner(Tracking(window_frames=3)).solve(problems)
    assert max(held) <= 2 * 3 + 1, held


def test_link_inputs_round_trip(whole):
    res = whole[0][0]
    li = LinkInput.of(res, [{} for _ in res.forces])
    assert len(li.s_mm) == len(res.forces)
    assert li.link(TrackLinker(2.0), 0) == list(range(1, len(res.forces) + 1))


@pytest.mark.slow
def test_a_long_live_source_holds_flat_memory():
    """150 pushed frames: what the runner holds stops growing once its window is full
    (the frames of the window, constant-size track summaries)."""
    import gc
    import tracemalloc

    from rodforce.solver.methods.sequence_frames import FrameData

    seq = make_sequences(4, 1, "held_pushed", n_frames=10)[0]
    rng = np.random.default_rng(4)
    base = _problems(seq, 4)
    coarse = dataclasses.replace(base[0].contacts, grid_spacing_mm=2.0)
    runner = SequenceRunner(Tracking(window_frames=4, causal=True))
    held = {}
    tracemalloc.start()
    try:
        for i in range(150):
            p = base[i % len(base)]
            pts = seq.frames[i % len(base)].noisy_points(0.1, rng)
            out = runner.push(dataclasses.replace(p, points_mm=pts, contacts=coarse))
            assert out.error is None, out.error
            if i + 1 in (30, 150):
                gc.collect()
                held[i + 1] = tracemalloc.get_traced_memory()[0]
                assert sum(isinstance(o, FrameData) for o in gc.get_objects()) <= 4
    finally:
        tracemalloc.stop()
    assert held[150] - held[30] < 1.0 * 2**20, held
    assert len(runner.linker._live) <= 6
