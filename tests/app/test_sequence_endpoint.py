"""POST /v1/estimate/sequence: the reply's shape, errors by frame, tracks."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from rodforce.errors import InputError
from rodforce.solver.evaluation.sequences import make_sequences
from rodforce.solver.methods.common import build_model
from rodforce.solver.methods.sequence_frames import sequence_noise
from tests.helpers import fields_of, problem_of_request


@pytest.fixture(scope="module")
def recording() -> dict:
    seq = make_sequences(1, 1, "held_pushed", n_frames=5)[0]
    return seq.to_request(seq.noisy_frames(np.random.default_rng(0)),
                          tracking={"window_frames": 4})


def test_sequence_reply_has_frames_with_track_ids_and_tracks(client, recording):
    r = client.post("/v1/estimate/sequence", json=recording)
    assert r.status_code == 200, r.text
    body = r.json()
    assert [f["id"] for f in body["frames"]] == [f["id"] for f in recording["frames"]]
    assert body["succeeded"] == 5 and body["failed"] == 0
    ids = {f["track_id"] for fr in body["frames"] for f in fr["forces"]}
    assert ids == {t["track_id"] for t in body["tracks"]} and len(ids) == 2
    first = body["frames"][0]
    assert first["solver"]["method"] == "sequence"
    assert first["solver"]["certificate"]["causal"] is False
    assert len(first["fit"]["shape_mm"]) > 50  # the fitted shape, for drawing
    for t in body["tracks"]:
        assert (t["first_frame"], t["last_frame"], t["frames_seen"]) == ("f00", "f04", 5)


def test_a_bad_frame_gets_its_own_error_and_the_rest_are_solved(client, recording):
    req = copy.deepcopy(recording)
    req["frames"][2]["centerline"]["points"] = [[0.0, 0.0]]
    body = client.post("/v1/estimate/sequence", json=req).json()
    bad = body["frames"][2]
    assert bad["id"] == "f02" and "error" in bad
    assert fields_of(bad["error"]) == ["frames[2].centerline.points"]
    assert body["failed"] == 1 and all("forces" in f for i, f in enumerate(body["frames"])
                                       if i != 2)


def test_a_frame_id_over_128_characters_is_that_frames_error(client, recording):
    req = copy.deepcopy(recording)
    req["frames"][1]["id"] = "x" * 129
    req["frames"][2]["id"] = "y" * 128
    body = client.post("/v1/estimate/sequence", json=req).json()
    bad = body["frames"][1]
    assert bad["id"] is None and fields_of(bad["error"]) == ["frames[1].id"]
    assert body["frames"][2]["id"] == "y" * 128 and "forces" in body["frames"][2]
    assert body["failed"] == 1


def test_a_window_too_large_to_hold_is_a_422(client, recording):
    req = copy.deepcopy(recording)
    req["tracking"] = {"window_frames": 64}
    req["contacts"] = {**req["contacts"], "grid_spacing_mm": 0.15}
    r = client.post("/v1/estimate/sequence", json=req)
    assert r.status_code == 422, r.text
    assert fields_of(r.json()) == ["tracking.window_frames"]


@pytest.mark.parametrize("tracking,field", [
    ({"window_frames": 0}, "tracking.window_frames"),
    ({"window_frames": 2.5}, "tracking.window_frames"),
    ({"max_drift_mm_per_frame": -1}, "tracking.max_drift_mm_per_frame"),
    ({"causal": "yes"}, "tracking.causal"),
    ({"pool_magnitudes": "no"}, "tracking.pool_magnitudes"),
    ({"lag": 3}, "tracking.lag"),
])
def test_bad_tracking_is_a_422_naming_the_field(client, recording, tracking, field):
    req = {**recording, "tracking": tracking}
    r = client.post("/v1/estimate/sequence", json=req)
    assert r.status_code == 422
    assert field in fields_of(r.json())


def test_no_frames_is_a_422(client, recording):
    r = client.post("/v1/estimate/sequence", json={**recording, "frames": []})
    assert r.status_code == 422 and "frames" in fields_of(r.json())


def test_known_positions_number_the_tracks_by_position(client, recording):
    req = copy.deepcopy(recording)
    req["method"] = "known"
    req["contacts"] = {"known_positions_mm": [43.0, 112.0]}
    body = client.post("/v1/estimate/sequence", json=req).json()
    for fr in body["frames"]:
        assert [f["track_id"] for f in fr["forces"]] == [1, 2]
        assert any("solves each frame alone" in w for w in fr["warnings"])


def test_a_recording_estimates_one_error_model_for_all_its_frames(client, recording):
    body = copy.deepcopy(recording)
    for fr in body["frames"]:
        fr["centerline"]["error_model"] = {"kernel": "estimate"}
    r = client.post("/v1/estimate/sequence", json=body)
    assert r.status_code == 200, r.text
    models = [fr["fit"]["error_model"] for fr in r.json()["frames"]]
    assert all(m["source"] == "estimated" for m in models)
    assert len({tuple(sorted(m.items())) for m in models}) == 1  # pooled: one model


def test_a_live_source_pools_its_latest_frames(recording):
    """Frames pushed one by one that ask for an estimate each get the model pooled over
    the frames so far (source estimated); one that is stated keeps its own."""
    import rodforce

    frames = [np.asarray(fr["centerline"]["points"], float) for fr in recording["frames"]]
    tracker = rodforce.Tracker(600.0, tracking={"window_frames": 4}, friction=recording[
        "friction"], error_model={"kernel": "estimate"})
    models = [tracker.push(p).to_dict()["fit"]["error_model"] for p in frames[:3]]
    assert all(m["source"] == "estimated" for m in models)
    stated = {"kernel": "white", "white_mm": 0.1}
    fixed = rodforce.Tracker(600.0, tracking={"window_frames": 4}, error_model=stated)
    assert fixed.push(frames[0]).to_dict()["fit"]["error_model"]["source"] == "request"


def test_a_frame_left_asking_for_an_estimate_is_told_so():
    """A frame that reaches the solver still asking for an estimate (its recording could
    not resolve it) gets an error naming the field, not a silent white-noise answer."""
    seq = make_sequences(1, 1, "held_pushed", n_frames=2)[0]
    req = seq.to_request(seq.noisy_frames(np.random.default_rng(1)))
    req["frames"][0]["centerline"]["error_model"] = {"kernel": "estimate"}
    prob = problem_of_request(req, 0)
    with pytest.raises(InputError) as exc:
        sequence_noise(prob, build_model(prob))
    assert exc.value.field == "centerline.error_model.kernel"
