"""``rodforce.track`` and ``rodforce.Tracker`` answer as ``POST /v1/estimate/sequence`` and
``/v1/stream`` do on the same frames (the same runner behind all four)."""

from __future__ import annotations

import copy
import functools

import numpy as np
import pytest

import rodforce
from tests.helpers import without_timing

ANSWER = ("forces", "fit")


@functools.cache
def _request() -> dict:
    """Five frames, two held contacts pushed harder, one bad frame, window 3."""
    from rodforce.solver.evaluation.sequences import make_sequences

    seq = make_sequences(12, 1, "held_pushed", n_frames=5)[0]
    body = seq.to_request(seq.noisy_frames(np.random.default_rng(12)),
                          tracking={"window_frames": 3})
    body["frames"][3]["centerline"]["points"] = body["frames"][3]["centerline"]["points"][:2]
    return body


def _library_settings(body: dict) -> tuple[float, dict]:
    ei = body["instrument"]["bending_stiffness_Nmm2"]
    kw = {k: body[k] for k in ("anchor", "contacts", "friction", "method") if k in body}
    return ei, kw


def _points(body: dict) -> list[np.ndarray]:
    return [np.array(f["centerline"]["points"], dtype=float) for f in body["frames"]]


def _answer(reply: dict) -> dict:
    return without_timing({k: reply[k] for k in ANSWER})


def test_track_gives_the_sequence_route(client):
    body = copy.deepcopy(_request())
    ei, kw = _library_settings(body)
    frames = [{"id": f["id"], "t_s": f["t_s"], "points_mm": p}
              for f, p in zip(body["frames"], _points(body), strict=True)]
    rec = rodforce.track(frames, ei, tracking=body["tracking"], **kw)
    http = client.post("/v1/estimate/sequence", json=body).json()
    assert len(rec.frames) == len(http["frames"]) == 5
    for res, rep in zip(rec.frames, http["frames"], strict=True):
        if "error" in rep:
            assert res.error is not None and not res.forces
            assert [e["field"] for e in res.error["errors"]] == \
                [e["field"] for e in rep["error"]["errors"]]
            continue
        assert res.error is None
        assert _answer(res.to_dict()) == _answer(rep)
    assert rec.ids == [f["id"] for f in body["frames"]]
    assert [(t.track_id, t.frames_seen) for t in rec.tracks] == \
        [(t["track_id"], t["frames_seen"]) for t in http["tracks"]]


def test_tracker_gives_the_stream(client):
    body = copy.deepcopy(_request())
    ei, kw = _library_settings(body)
    settings = {k: v for k, v in body.items() if k != "frames"}
    tracker = rodforce.Tracker(ei, tracking=body["tracking"], **kw)
    with client.websocket_connect("/v1/stream") as ws:
        ws.send_json({"settings": settings})
        assert ws.receive_json()["type"] == "ready"
        for f, points in zip(body["frames"], _points(body), strict=True):
            ws.send_json(f)
            rep = ws.receive_json()
            if "error" in rep:
                with pytest.raises(rodforce.InputError) as exc:
                    tracker.push(points, t_s=f["t_s"], id=f["id"])
                assert f"frame.{exc.value.field}" in \
                    [e["field"] for e in rep["error"]["errors"]]
                continue
            res = tracker.push(points, t_s=f["t_s"], id=f["id"])
            assert _answer(res.to_dict()) == _answer(rep)
        ws.send_json({"type": "end"})
        tracks = ws.receive_json()["tracks"]
    assert [(t.track_id, t.frames_seen) for t in tracker.tracks] == \
        [(t["track_id"], t["frames_seen"]) for t in tracks]


@pytest.mark.parametrize("kwargs,field", [
    ({"tracking": {"window_frames": 0}}, "tracking.window_frames"),
    ({"tracking": {"windows": 3}}, "tracking.windows"),
    ({"friction": {"coefficient": 5.0}}, "friction.coefficient"),
    ({"method": "best"}, "method"),
])
def test_bad_settings_raise_at_once(kwargs, field):
    with pytest.raises(rodforce.InputError) as exc:
        rodforce.track([np.zeros((3, 2))], 600.0, **kwargs)
    assert exc.value.field == field
    with pytest.raises(rodforce.InputError) as exc:
        rodforce.Tracker(600.0, **kwargs)
    assert exc.value.field == field


def test_a_tracker_is_causal_and_checks_its_frames():
    with pytest.raises(rodforce.InputError) as exc:
        rodforce.Tracker(600.0, tracking={"causal": False})
    assert exc.value.field == "tracking.causal"
    tracker = rodforce.Tracker(600.0)
    with pytest.raises(rodforce.InputError) as exc:
        tracker.push(np.zeros((3, 2)), id="x" * 129)
    assert exc.value.field == "id"
    # in a recording a bad frame is that frame's error, as in the HTTP reply
    rec = rodforce.track([{"points": np.zeros((3, 2))}], 600.0)
    assert rec.frames[0].error["errors"][0]["field"] == "frames[0].points"
    assert rec.frames[0].status == "failed" and rec.frames[0].forces == []
