"""The pooled sequence method against the independent simulator's sequences."""

from __future__ import annotations

import numpy as np
import pytest

from rodforce.errors import InputError
from rodforce.solver.evaluation.sequences import make_sequences
from rodforce.solver.methods.estimate import estimate
from rodforce.solver.methods.sequence import Tracking
from rodforce.solver.methods.sequence_runner import SequenceRunner
from rodforce.solver.methods.tracks import TrackLinker
from tests.helpers import problem_of_request


def _problems(seq, seed=0, method="global"):
    req = seq.to_request(seq.noisy_frames(np.random.default_rng(seed)), method=method)
    return [problem_of_request(req, i) for i in range(len(req["frames"]))]


@pytest.fixture(scope="module")
def held():
    """Contacts held still while pushed harder, 8 frames, 0.1 mm white noise."""
    seq = make_sequences(1, 1, "held_pushed", n_frames=8)[0]
    return seq, _problems(seq)


def _solve(problems, tracking, **kw):
    """``(results or exceptions, linker)`` of a recording."""
    runner = SequenceRunner(tracking)
    outs = runner.solve(problems, **kw)
    return [o.result if o.error is None else o.error for o in outs], runner.linker


@pytest.fixture(scope="module")
def held_results(held):
    return _solve(held[1], Tracking(window_frames=8))


def test_pooled_sequence_finds_every_contact_and_keeps_its_id(held, held_results):
    seq, _ = held
    results, linker = held_results
    for fr, res in zip(seq.frames, results, strict=True):
        assert len(res.forces) == len(fr.true_s_mm)
        err = np.abs(np.sort([f.s_mm for f in res.forces]) - fr.true_s_mm)
        assert np.all(err < 2.0), err
        assert res.method == "sequence" and res.certificate["window_frames"][1] >= 7
    ids = [tuple(f.track_id for f in sorted(r.forces, key=lambda f: f.s_mm)) for r in results]
    assert len(set(ids)) == 1  # noise alone adds no track and switches no id
    assert len(linker.tracks) == seq.n_tracks


def test_pooling_narrows_the_position_intervals(held, held_results):
    seq, problems = held
    results, _ = held_results
    # frames in the middle of their window (its ends extrapolate the trajectory)
    alone = [estimate(p) for p in problems[3:6]]
    w_pool = [np.diff(f.s_ci95_range_mm)[0] for r in results[3:6] for f in r.forces]
    w_alone = [np.diff(f.s_ci95_range_mm)[0] for r in alone for f in r.forces]
    assert len(w_pool) == len(w_alone)
    assert np.median(w_pool) < 0.75 * np.median(w_alone)
    # and still cover the truth
    covered = [lo <= ts <= hi for r, fr in zip(results, seq.frames, strict=False)
               for f, ts in zip(sorted(r.forces, key=lambda f: f.s_mm), fr.true_s_mm,
                                strict=True)
               for lo, hi in [f.s_ci95_range_mm]]
    assert np.mean(covered) >= 0.8


def test_pooled_magnitudes_are_closer_to_the_truth(held, held_results):
    """Each contact's magnitude pooled along its span beats each frame's own (the
    frames' noise is independent) and its intervals still cover the truth."""
    seq, problems = held
    pooled, _ = held_results
    own, _ = _solve(problems, Tracking(window_frames=8, pool_magnitudes=False))

    def rel(results):
        return np.array([abs(f.magnitude_mN - np.linalg.norm(tf)) / np.linalg.norm(tf)
                         for r, fr in zip(results, seq.frames, strict=True)
                         for f, tf in zip(sorted(r.forces, key=lambda f: f.s_mm),
                                          fr.true_forces_mN, strict=True)])

    # most are pooled (the line test or a narrower own interval may keep a frame's own)
    assert np.mean([v for r in pooled for v in r.certificate["magnitudes_pooled_by_force"]]
                   ) >= 0.6
    assert not any(any(r.certificate["magnitudes_pooled_by_force"]) for r in own)
    assert np.mean(rel(pooled)) < 0.8 * np.mean(rel(own))
    covered = [lo <= np.linalg.norm(tf) <= hi
               for r, fr in zip(pooled, seq.frames, strict=True)
               for f, tf in zip(sorted(r.forces, key=lambda f: f.s_mm), fr.true_forces_mN,
                                strict=True)
               for lo, hi in [f.ci95_range_mN]]
    assert np.mean(covered) >= 0.8


def test_causal_frames_do_not_depend_on_later_frames(held):
    _, problems = held
    full, _ = _solve(problems, Tracking(window_frames=4, causal=True))
    part, _ = _solve(problems[:5], Tracking(window_frames=4, causal=True))
    for a, b in zip(full[:5], part, strict=True):
        assert a.to_dict()["forces"] == b.to_dict()["forces"]


def test_the_stream_session_is_the_causal_sequence(held):
    _, problems = held
    seq_res, _ = _solve(problems[:4], Tracking(window_frames=3, causal=True))
    runner = SequenceRunner(Tracking(window_frames=3, causal=True))
    for i, p in enumerate(problems[:4]):
        out = runner.push(p)
        assert out.index == i
        assert out.result.to_dict()["forces"] == seq_res[i].to_dict()["forces"]


def test_a_bad_frame_is_its_own_entry_and_the_rest_are_pooled(held):
    seq, problems = held
    items = list(problems[:5])
    items[2] = InputError("centerline.points", "broken")
    results, _ = _solve(items, Tracking(window_frames=4))
    assert results[2] is items[2]
    assert all(len(r.forces) == len(seq.frames[i].true_s_mm)
               for i, r in enumerate(results) if i != 2)


def test_other_methods_solve_each_frame_alone_and_say_so(held):
    seq, _ = held
    problems = _problems(seq, method="convex")[:2]
    results, _ = _solve(problems, Tracking())
    assert all(r.method == "convex" for r in results)
    assert any("solves each frame alone" in w for w in results[0].warnings)
    assert all(f.track_id is not None for f in results[1].forces)


@pytest.mark.parametrize("field,value", [("window_frames", 0), ("window_frames", 65),
                                         ("max_drift_mm_per_frame", -1.0),
                                         ("pool_magnitudes", 1)])
def test_tracking_settings_are_checked(field, value):
    with pytest.raises(InputError) as exc:
        Tracking(**{field: value}).validate()
    assert exc.value.field == f"tracking.{field}"


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["appearing", "tip_liftoff"])
def test_contacts_appear_and_vanish_when_the_data_say_so(scenario):
    seq = make_sequences(5, 1, scenario, n_frames=12)[0]
    results, _ = _solve(_problems(seq, 3), Tracking())
    true = np.array([len(f.true_s_mm) for f in seq.frames])
    got = np.array([len(r.forces) for r in results])
    assert np.mean(got == true) >= 10 / 12, (true, got)
    assert got.min() < got.max()  # the count changes within the sequence


def test_linker_gates_by_drift_side_and_memory():
    lk = TrackLinker(max_drift_mm_per_frame=2.0)
    a = lk.link(0, np.array([30.0, 80.0]), np.array([1.0, -1.0]), np.array([50.0, 60.0]))
    b = lk.link(1, np.array([31.5, 80.5]), np.array([1.0, -1.0]), np.array([50.0, 60.0]))
    assert a == b
    c = lk.link(2, np.array([31.0]), np.array([-1.0]), np.array([50.0]))  # other side
    assert c[0] not in a
    d = lk.link(9, np.array([80.0]), np.array([-1.0]), np.array([60.0]))  # too long unseen
    assert d[0] not in a
    e = lk.link(10, np.array([89.0]), np.array([-1.0]), np.array([60.0]),
                earlier=[{9: 81.0}])  # the window places it near the last track
    assert e == d
