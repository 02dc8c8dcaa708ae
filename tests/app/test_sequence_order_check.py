"""The point-order check once per sequence and stream, through the service
(``POST /v1/estimate/sequence`` and ``/v1/stream``: app/sequences.py and app/stream.py
run the solver's sequence runner, which carries the order the earlier frames settled).

The frames have known positions and a correlated error, so that each frame alone is
fitted read the other way round too; see tests/solver/test_order_once.py for the rule.
"""

from __future__ import annotations

import copy
import functools

import numpy as np
import pytest

N_FRAMES = 6


@functools.cache
def _request() -> dict:
    from rodforce.solver.evaluation.sequences import make_sequences

    seq = make_sequences(7, 1, "held_pushed", n_frames=N_FRAMES)[0]
    points = seq.noisy_frames(np.random.default_rng(0), noise="smooth", sigma_mm=0.2)
    body = seq.to_request(points, method="known")
    body["contacts"] = {"known_positions_mm": seq.frames[-1].true_s_mm.tolist()}
    return body


@pytest.fixture
def body() -> dict:
    return copy.deepcopy(_request())


def _order_warned(frame: dict) -> bool:
    return any(w.startswith("centerline.order") for w in frame["warnings"])


def test_a_sequence_request_checks_the_order_once(client, body, other_fits):
    r = client.post("/v1/estimate/sequence", json=body)
    assert r.status_code == 200, r.text
    assert r.json()["failed"] == 0
    assert not any(_order_warned(f) for f in r.json()["frames"])
    assert other_fits[0] == 1


def test_a_frame_sent_the_wrong_way_round_is_still_warned(client, body, other_fits):
    turned = body["frames"][3]["centerline"]
    turned["points"] = turned["points"][::-1]
    r = client.post("/v1/estimate/sequence", json=body)
    assert r.status_code == 200, r.text
    assert [_order_warned(f) for f in r.json()["frames"]] == [False, False, False, True,
                                                            False, False]
    # the first frame, the turned one, and the next (the memory was unsettled by it)
    assert other_fits[0] == 3


def test_a_stream_checks_the_order_once(client, body, other_fits):
    settings = {k: v for k, v in body.items() if k != "frames"}
    with client.websocket_connect("/v1/stream") as ws:
        ws.send_json({"settings": settings})
        assert ws.receive_json()["type"] == "ready"
        replies = []
        for frame in body["frames"]:
            ws.send_json(frame)
            replies.append(ws.receive_json())
        ws.send_json({"type": "end"})
        assert ws.receive_json()["type"] == "tracks"
    assert [r["type"] for r in replies] == ["frame"] * N_FRAMES
    assert not any(_order_warned(r) for r in replies)
    assert other_fits[0] == 1
