"""``/v1/stream``: the WebSocket of live frames (app/stream.py).

The protocol end to end on the test client: settings, one reply per frame with track
ids, the same replies as ``POST /v1/estimate/sequence`` with ``causal: true``, bad
settings / frames / messages, the API key checked before the upgrade, the limits, and
the newest-frame-wins skipping (on the live client and on its component alone).
"""

from __future__ import annotations

import asyncio
import copy
import functools
import json
import logging
import time

import numpy as np
import pytest
from starlette.testclient import WebSocketDenialResponse
from starlette.websockets import WebSocketDisconnect

from rodforce.app import stream as stream_mod
from rodforce.app.middleware import ServiceMiddleware
from rodforce.app.service import Service
from rodforce.app.settings import Settings
from rodforce.app.stream import Latest, close_reason
from tests.helpers import fields_of, running_app, without_timing

KEY = "stream key"
TRACKING = {"window_frames": 3, "causal": True}


@functools.cache
def _request() -> dict:
    """A 6-frame sequence request (two held contacts, pushed), causal window of 3."""
    from rodforce.solver.evaluation.sequences import make_sequences

    seq = make_sequences(11, 1, "held_pushed", n_frames=6)[0]
    return seq.to_request(seq.noisy_frames(np.random.default_rng(11)), tracking=TRACKING)


@pytest.fixture
def request_body() -> dict:
    return copy.deepcopy(_request())


def _split(body: dict) -> tuple[dict, list[dict]]:
    settings = {k: v for k, v in body.items() if k != "frames"}
    return settings, body["frames"]


def _closed(ws) -> WebSocketDisconnect:
    """Read until the server closes; the close (messages before it are dropped)."""
    for _ in range(50):
        try:
            ws.receive_json()
        except WebSocketDisconnect as exc:
            return exc
    raise AssertionError("the server did not close")


def _error_then_close(ws) -> tuple[dict, WebSocketDisconnect]:
    msg = ws.receive_json()
    assert msg["type"] == "error", msg
    return msg["error"], _closed(ws)


def _open(ws, settings: dict) -> dict:
    ws.send_json({"settings": settings})
    ready = ws.receive_json()
    assert ready["type"] == "ready", ready
    return ready


# -- the protocol -------------------------------------------------------------------------
def test_stream_replies_equal_the_causal_sequence(client, request_body):
    """Frames sent one at a time (each reply awaited) get exactly the replies of
    ``POST /v1/estimate/sequence`` with ``causal: true``, track ids included; ``end``
    gives the same tracks."""
    settings, frames = _split(request_body)
    replies = []
    with client.websocket_connect("/v1/stream") as ws:
        ready = _open(ws, settings)
        assert ready["tracking"] == {"window_frames": 3, "causal": True,
                                     "max_drift_mm_per_frame": 2.0}
        assert ready["limits"]["max_message_bytes"] == 5 * 1024 * 1024
        for frame in frames:
            ws.send_json(frame)
            replies.append(ws.receive_json())
        ws.send_json({"type": "end"})
        tracks = ws.receive_json()
        closed = _closed(ws)
    assert closed.code == 1000
    assert [r["type"] for r in replies] == ["frame"] * len(frames)
    assert [r["index"] for r in replies] == list(range(len(frames)))
    assert [r["id"] for r in replies] == [f["id"] for f in frames]
    assert all(r["skipped"] == [] for r in replies)
    ids = [f["track_id"] for r in replies for f in r["forces"]]
    assert ids and all(isinstance(i, int) and i >= 1 for i in ids)

    r = client.post("/v1/estimate/sequence", json=request_body)
    assert r.status_code == 200, r.text
    batch = r.json()
    assert batch["failed"] == 0
    streamed = [{k: v for k, v in rep.items() if k not in ("type", "skipped")}
                for rep in replies]
    assert without_timing(streamed) == without_timing(batch["frames"])
    assert tracks["type"] == "tracks" and tracks["reason"] == "end"
    assert tracks["tracks"] == batch["tracks"] and len(tracks["tracks"]) >= 1
    assert (tracks["frames_received"], tracks["frames_solved"], tracks["frames_skipped"]) == \
        (len(frames), len(frames), 0)


def test_bad_settings_close_1008_naming_the_field(client, request_body):
    settings, _ = _split(request_body)
    settings["tracking"] = {"window_frames": 0, "causal": True}
    with client.websocket_connect("/v1/stream") as ws:
        ws.send_json({"settings": settings})
        error, closed = _error_then_close(ws)
    assert closed.code == 1008
    assert closed.reason.startswith("settings.tracking.window_frames: ")
    assert fields_of(error) == ["settings.tracking.window_frames"]
    assert error["request_id"]
    # the same words as the HTTP 422 of the sequence route
    r = client.post("/v1/estimate/sequence", json={**request_body, "tracking": {
        "window_frames": 0}})
    assert r.status_code == 422
    assert closed.reason == "settings." + r.json()["message"]

    # not wrapped in {"settings": ...}: both problems named
    with client.websocket_connect("/v1/stream") as ws:
        ws.send_json(settings)
        error, closed = _error_then_close(ws)
    assert closed.code == 1008
    assert "settings" in fields_of(error) and "instrument" in fields_of(error)


def test_long_reasons_are_cut_to_a_close_frame():
    text = "settings.contacts: " + "é" * 200
    cut = close_reason(text)
    assert len(cut.encode("utf-8")) <= 123 and cut.endswith("...")
    assert cut.startswith("settings.contacts: é")
    assert close_reason("short") == "short"


def test_bad_frame_gets_an_error_entry_and_the_stream_goes_on(client, request_body):
    settings, frames = _split(request_body)
    bad = copy.deepcopy(frames[0])
    bad["centerline"]["points"][2][1] = "x"
    with client.websocket_connect("/v1/stream") as ws:
        _open(ws, settings)
        ws.send_json(bad)
        first = ws.receive_json()
        ws.send_json({"type": "frame", **frames[1]}, mode="binary")  # typed, as bytes
        second = ws.receive_json()
        ws.send_json({"type": "end"})
        tracks = ws.receive_json()
        assert _closed(ws).code == 1000
    assert first["type"] == "frame" and first["index"] == 0 and first["id"] == bad["id"]
    assert fields_of(first["error"]) == ["frame.centerline.points[2][1]"]
    assert first["error"]["request_id"]
    assert second["index"] == 1 and "error" not in second and second["forces"]
    assert all(f["track_id"] >= 1 for f in second["forces"])
    assert tracks["frames_failed"] == 1 and tracks["frames_solved"] == 1
    assert all(t["first_index"] == 1 for t in tracks["tracks"])


@pytest.mark.parametrize("text, code, field", [
    ("not json", 1003, "message"),
    ("[1, 2]", 1003, "message"),
    ('{"type": "settings", "settings": {}}', 1008, "type"),
])
def test_bad_messages_close_the_stream(client, request_body, text, code, field):
    settings, _ = _split(request_body)
    with client.websocket_connect("/v1/stream") as ws:
        _open(ws, settings)
        ws.send_text(text)
        error, closed = _error_then_close(ws)
    assert closed.code == code
    assert fields_of(error) == [field] and closed.reason.startswith(f"{field}: ")


def test_not_ready_closes_1013(client, request_body):
    svc = client.app.state.service
    svc.ready.clear()
    try:
        with client.websocket_connect("/v1/stream") as ws:
            error, closed = _error_then_close(ws)
    finally:
        svc.ready.set()
    assert closed.code == 1013 and "warming up" in closed.reason
    assert error["error"] == "not_ready"


def test_client_leaving_mid_solve_is_clean(client, request_body):
    """The client closes while its frame is being solved: the handler ends without an
    error (the test client re-raises one), and the next stream is served."""
    settings, frames = _split(request_body)
    with client.websocket_connect("/v1/stream") as ws:
        _open(ws, settings)
        ws.send_json(frames[0])
    with client.websocket_connect("/v1/stream") as ws:
        _open(ws, settings)
        ws.send_json({"type": "end"})
        assert ws.receive_json()["tracks"] == []
        assert _closed(ws).code == 1000


# -- skipping: the newest frame wins ------------------------------------------------------
def test_frames_sent_faster_than_solved_are_skipped(client, request_body, monkeypatch):
    """While a frame is solved (slowed to 0.4 s here), the frames that arrive replace one
    another: only the newest is solved next, the others are listed in its ``skipped``."""
    real = stream_mod.StreamRun.push

    def slow_push(self, index, raw):
        time.sleep(0.4)
        return real(self, index, raw)

    monkeypatch.setattr(stream_mod.StreamRun, "push", slow_push)
    settings, frames = _split(request_body)
    replies = []
    with client.websocket_connect("/v1/stream") as ws:
        _open(ws, settings)
        ws.send_json(frames[0])
        time.sleep(0.1)  # frame 0 is being solved
        for frame in frames[1:]:
            ws.send_json(frame)
        ws.send_json({"type": "end"})
        while (msg := ws.receive_json())["type"] == "frame":
            replies.append(msg)
        assert msg["type"] == "tracks"
        assert _closed(ws).code == 1000
    ids = [f["id"] for f in frames]
    assert [r["id"] for r in replies] == [ids[0], ids[-1]]  # the first, then the newest
    assert replies[1]["index"] == len(frames) - 1
    assert replies[0]["skipped"] == [] and replies[1]["skipped"] == ids[1:-1]
    assert msg["frames_skipped"] == len(frames) - 2 and msg["skipped"] == []
    assert all("error" not in r and r["forces"] for r in replies)


def _run(coro):
    return asyncio.run(coro)


def test_latest_keeps_only_the_newest_frame():
    async def scenario():
        latest = Latest()
        latest.put(0, {"id": "a"})
        assert await latest.take() == (0, {"id": "a"}, [])
        assert latest.busy and not latest.waiting
        for i, name in enumerate(("b", "c", "d"), start=1):
            latest.put(i, {"id": name})
        latest.put(4, {})  # no id: named by its index
        latest.put(5, {"id": "f"})
        index, raw, skipped = await latest.take()
        assert (index, raw) == (5, {"id": "f"})
        assert skipped == [(1, "b"), (2, "c"), (3, "d"), (4, 4)]
        # a waiting take wakes on put
        waiter = asyncio.create_task(latest.take())
        await asyncio.sleep(0)
        assert not waiter.done()
        latest.put(6, {"id": "g"})
        assert (await waiter)[:2] == (6, {"id": "g"})
        # closing with draining hands out the waiting frame, then None
        latest.put(7, {"id": "h"})
        latest.close(drain=True)
        assert (await latest.take())[0] == 7
        assert await latest.take() is None and not latest.busy
        # closing without: the waiting frame is skipped, reported as left over
        other = Latest()
        other.put(0, {"id": "x"})
        other.close(drain=False)
        assert await other.take() is None
        assert other.leftover() == [(0, "x")] and other.skipped_total == 1
        assert latest.skipped_total == 4

    _run(scenario())


# -- the API key, before the upgrade ------------------------------------------------------
@pytest.fixture(scope="module")
def keyed():
    with running_app(workers=1, api_key=KEY) as c:
        yield c


@pytest.mark.parametrize("headers, what", [({}, "missing"), ({"X-API-Key": KEY + "!"}, "wrong")])
def test_api_key_is_checked_before_the_upgrade(keyed, headers, what):
    with pytest.raises(WebSocketDenialResponse) as info:
        with keyed.websocket_connect("/v1/stream", headers=headers):
            pass  # pragma: no cover - never accepted
    denial = info.value
    assert denial.status_code == 401
    assert denial.json()["message"] == f"X-API-Key: {what} API key"
    assert denial.headers["x-request-id"]


def test_the_right_key_opens_the_stream(keyed, request_body):
    settings, _ = _split(request_body)
    settings["tracking"] = {**TRACKING, "causal": False}
    with keyed.websocket_connect("/v1/stream", headers={"X-API-Key": KEY}) as ws:
        ready = _open(ws, settings)
        assert ready["tracking"]["causal"] is True  # a stream is causal whatever is asked
        assert [w.split(":")[0] for w in ready["warnings"]] == ["settings.tracking.causal"]
        ws.send_json({"type": "end"})
        assert ws.receive_json()["type"] == "tracks"
        assert _closed(ws).code == 1000


def test_refusal_without_the_denial_extension_is_a_plain_close():
    """A server without the ASGI denial response gets ``websocket.close`` before the
    accept, which it answers with HTTP 403; the app is never called."""
    svc = Service(Settings(workers=1, api_key=KEY), logging.getLogger("test"))
    called = []

    async def app(scope, receive, send):  # pragma: no cover - must not run
        called.append(scope)

    mw = ServiceMiddleware(app, service=svc, routes=frozenset({"/v1/stream"}))
    sent = []

    async def send(message):
        sent.append(message)

    async def receive():
        return {"type": "websocket.connect"}

    scope = {"type": "websocket", "path": "/v1/stream", "headers": []}
    _run(mw(scope, receive, send))
    assert sent == [{"type": "websocket.close", "code": 1008}] and not called
    sent.clear()
    _run(mw({**scope, "extensions": {"websocket.http.response": {}}}, receive, send))
    assert [m["type"] for m in sent] == ["websocket.http.response.start",
                                         "websocket.http.response.body"]
    assert sent[0]["status"] == 401 and not called
    svc.pool.shutdown()


# -- limits -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def limited():
    with running_app(workers=1, stream_idle_s=0.4, stream_max_message_bytes=4000,
                     stream_max_frames=2) as c:
        yield c


def test_oversized_message_closes_1009(limited, request_body):
    settings, frames = _split(request_body)
    assert len(json.dumps(frames[0])) > 4000
    with limited.websocket_connect("/v1/stream") as ws:
        ready = _open(ws, settings)
        assert ready["limits"] == {"max_frames": 2, "max_message_bytes": 4000, "idle_s": 0.4}
        ws.send_json(frames[0])
        error, closed = _error_then_close(ws)
    assert closed.code == 1009 and "RODFORCE_STREAM_MAX_MESSAGE_BYTES" in closed.reason
    assert error["error"] == "payload_too_large" and fields_of(error) == ["message"]


def test_idle_stream_is_closed_with_its_tracks(limited, request_body):
    settings, _ = _split(request_body)
    with limited.websocket_connect("/v1/stream") as ws:
        _open(ws, settings)
        msg = ws.receive_json()  # nothing sent: the server gives up after 0.4 s
        closed = _closed(ws)
    assert msg["type"] == "tracks" and msg["reason"] == "idle"
    assert closed.code == 1001 and closed.reason.startswith("idle")
    with limited.websocket_connect("/v1/stream") as ws:  # no settings either
        closed = _closed(ws)
    assert closed.code == 1001 and "no settings message" in closed.reason


def test_frames_beyond_the_limit_end_the_stream(limited, request_body):
    settings, _ = _split(request_body)
    tiny = {"centerline": {"points": [[0.0, 0.0], [1.0, 0.0]]}}  # small, and not solvable
    with limited.websocket_connect("/v1/stream") as ws:
        _open(ws, settings)
        for i in range(2):
            ws.send_json({"id": i, **tiny})
            reply = ws.receive_json()
            assert reply["index"] == i and "error" in reply
        ws.send_json({"id": 2, **tiny})
        msg = ws.receive_json()
        closed = _closed(ws)
    assert msg["type"] == "tracks" and msg["reason"] == "max_frames"
    assert msg["frames_received"] == 2
    assert closed.code == 1008 and "RODFORCE_STREAM_MAX_FRAMES" in closed.reason


def test_stream_settings_from_the_environment():
    s = Settings.from_env({"RODFORCE_STREAM_IDLE_S": "2.5", "RODFORCE_STREAM_MAX_FRAMES": "10",
                           "RODFORCE_STREAM_MAX_MESSAGE_BYTES": "1000"})
    assert (s.stream_idle_s, s.stream_max_frames, s.stream_message_limit) == (2.5, 10, 1000)
    s = Settings.from_env({"RODFORCE_MAX_BODY_MB": "1"})
    assert s.stream_message_limit == 1024 * 1024  # default: the body limit
    for name, value in (("STREAM_IDLE_S", "0"), ("STREAM_MAX_FRAMES", "many"),
                        ("STREAM_MAX_MESSAGE_BYTES", "0")):
        with pytest.raises(ValueError, match=f"RODFORCE_{name}"):
            Settings.from_env({f"RODFORCE_{name}": value})
