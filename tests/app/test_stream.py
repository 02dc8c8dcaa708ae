"""``/v1/stream``: the WebSocket of live frames (app/stream.py).

The protocol end to end on the test client: settings, one reply per frame with track
ids, the same replies as ``POST /v1/estimate/sequence`` with ``causal: true``, bad
settings / frames / messages, the handshake (``Origin``, the API key as a header or as
the subprotocol a browser can send, checked before the upgrade), the limits (streams
open, frame ids, the skip bookkeeping), and the newest-frame-wins skipping (on the live
client and on its component alone).
"""

from __future__ import annotations

import asyncio
import contextlib
import copy
import dataclasses
import functools
import json
import logging
import time

import numpy as np
import pytest
from starlette.testclient import WebSocketDenialResponse
from starlette.websockets import WebSocketDisconnect

from rodforce.app import stream as stream_mod
from rodforce.app.jsonlog import JsonFormatter
from rodforce.app.middleware import ServiceMiddleware, origin_allowed
from rodforce.app.service import Service
from rodforce.app.settings import Settings
from rodforce.app.stream import MAX_SKIPPED_NAMES, Latest, Skipped, close_reason
from tests.helpers import fields_of, running_app, without_timing

KEY = "stream-key_0.9~"  # every kind of character a key may have
ALLOWED = "https://viewer.example"  # RODFORCE_CORS_ORIGINS of the keyed app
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
                                     "max_drift_mm_per_frame": 2.0, "pool_magnitudes": True}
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
    streamed = [{k: v for k, v in rep.items()
                 if k not in ("type", "skipped", "skipped_count")} for rep in replies]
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
    assert [r["skipped_count"] for r in replies] == [0, len(frames) - 2]
    assert msg["frames_skipped"] == len(frames) - 2 and msg["skipped"] == []
    assert msg["skipped_count"] == 0
    assert all("error" not in r and r["forces"] for r in replies)


def _run(coro):
    return asyncio.run(coro)


def test_latest_keeps_only_the_newest_frame():
    async def scenario():
        latest = Latest()
        latest.put(0, {"id": "a"})
        assert await latest.take() == (0, {"id": "a"}, Skipped())
        assert latest.busy and not latest.waiting
        for i, name in enumerate(("b", "c", "d"), start=1):
            latest.put(i, {"id": name})
        latest.put(4, {})  # no id: named by its index
        latest.put(5, {"id": "f"})
        index, raw, skipped = await latest.take()
        assert (index, raw) == (5, {"id": "f"})
        assert skipped == Skipped(4, ("b", "c", "d", 4))
        assert skipped.reply() == {"skipped": ["b", "c", "d", 4], "skipped_count": 4}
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
        assert other.leftover() == Skipped(1, ("x",)) and other.skipped_total == 1
        assert other.leftover() == Skipped()  # handed out once
        assert latest.skipped_total == 4

    _run(scenario())


def test_skip_bookkeeping_is_bounded():
    """A client flooding frames while one is solved: one frame waits, the skipped ones are
    a count and the names of the last MAX_SKIPPED_NAMES (their indices follow from the
    count: the frames just before the one handed out)."""
    async def scenario():
        latest = Latest()
        n = 10 * MAX_SKIPPED_NAMES
        for i in range(n):
            latest.put(i, {"id": f"frame-{i}"})
        assert len(latest._names) == MAX_SKIPPED_NAMES
        index, _, skipped = await latest.take()
        assert index == n - 1 and skipped.count == n - 1
        assert skipped.names == tuple(f"frame-{i}" for i in range(n - 1 - MAX_SKIPPED_NAMES,
                                                                   n - 1))
        assert latest.skipped_total == n - 1
        latest.put(n, {"id": "next"})
        assert (await latest.take())[2] == Skipped()  # nothing carried over

    _run(scenario())


# -- the API key, before the upgrade ------------------------------------------------------
@pytest.fixture(scope="module")
def keyed():
    with running_app(workers=1, api_key=KEY, cors_origins=(ALLOWED,)) as c:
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


@pytest.mark.parametrize("protocols, what", [
    (["rodforce", "key." + KEY + "!"], "wrong"),
    (["rodforce", "key."], "wrong"),
    (["key.wrong-key", "rodforce"], "wrong"),
])
def test_a_wrong_subprotocol_key_is_refused_before_the_upgrade(keyed, protocols, what):
    """The key as a browser can send it, ``Sec-WebSocket-Protocol: rodforce, key.<key>``:
    refused like a wrong header, the field named as where the key came from."""
    with pytest.raises(WebSocketDenialResponse) as info:
        with keyed.websocket_connect("/v1/stream", subprotocols=protocols):
            pass  # pragma: no cover - never accepted
    denial = info.value
    assert denial.status_code == 401
    body = denial.json()
    assert body["message"] == f"Sec-WebSocket-Protocol: {what} API key"
    assert fields_of(body) == ["Sec-WebSocket-Protocol"]
    assert KEY not in denial.text


def test_rodforce_alone_on_a_keyed_server_is_a_missing_key(keyed):
    with pytest.raises(WebSocketDenialResponse) as info:
        with keyed.websocket_connect("/v1/stream", subprotocols=["rodforce"]):
            pass  # pragma: no cover - never accepted
    assert info.value.status_code == 401
    assert info.value.json()["message"] == "X-API-Key: missing API key"


def test_the_subprotocol_key_opens_the_stream_and_rodforce_is_selected(keyed, request_body):
    settings, frames = _split(request_body)
    with keyed.websocket_connect("/v1/stream",
                                 subprotocols=["rodforce", "key." + KEY]) as ws:
        assert ws.accepted_subprotocol == "rodforce"  # never the key's
        _open(ws, settings)
        ws.send_json(frames[0])
        reply = ws.receive_json()
        assert reply["index"] == 0 and reply["forces"]
        ws.send_json({"type": "end"})
        assert ws.receive_json()["type"] == "tracks"
        assert _closed(ws).code == 1000


def test_no_subprotocol_is_selected_unless_rodforce_is_offered(client):
    with client.websocket_connect("/v1/stream", subprotocols=["rodforce"]) as ws:
        assert ws.accepted_subprotocol == "rodforce"  # no key needed, none given
    with client.websocket_connect("/v1/stream",
                                  subprotocols=["rodforce", "key.anything"]) as ws:
        assert ws.accepted_subprotocol == "rodforce"  # a key the server does not need
    with client.websocket_connect("/v1/stream", subprotocols=["other"]) as ws:
        assert ws.accepted_subprotocol is None
    with client.websocket_connect("/v1/stream") as ws:
        assert ws.accepted_subprotocol is None


def test_the_key_is_never_logged(keyed, request_body):
    """Refused and accepted handshakes, key in the header and in the subprotocol: no log
    line of the service carries the key (the subprotocol header is never logged)."""
    lines: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record):
            lines.append(JsonFormatter().format(record))

    log = logging.getLogger("rodforce")
    handler, level = Keep(logging.DEBUG), log.level
    log.addHandler(handler)
    log.setLevel(logging.DEBUG)
    settings, _ = _split(request_body)
    try:
        for protocols in (["rodforce", "key." + KEY + "x"], ["rodforce", "key." + KEY]):
            with contextlib.suppress(WebSocketDenialResponse):
                with keyed.websocket_connect("/v1/stream", subprotocols=protocols) as ws:
                    _open(ws, settings)
                    ws.send_json({"type": "end"})
                    ws.receive_json()
        with keyed.websocket_connect("/v1/stream", headers={"X-API-Key": KEY}) as ws:
            _open(ws, settings)
    finally:
        log.removeHandler(handler)
        log.setLevel(level)
    assert any('"websocket refused"' in line for line in lines)
    assert sum('"msg": "stream"' in line for line in lines) == 2
    assert not [line for line in lines if KEY in line]


@pytest.mark.parametrize("name, value, shown", [
    ("sec-websocket-protocol", f"rodforce, key.{KEY}", "rodforce, key.[redacted]"),
    ("Sec-WebSocket-Protocol", f"key.{KEY},rodforce", "key.[redacted],rodforce"),
    ("x-api-key", KEY, "[redacted]"),
    ("sec-websocket-protocol", "rodforce", "rodforce"),
    ("host", "127.0.0.1:8000", "127.0.0.1:8000"),
])
def test_handshake_headers_logged_at_debug_are_masked(name, value, shown):
    """uvicorn hands its logger to the websockets library, which logs every handshake
    header at debug level (RODFORCE_LOG_LEVEL=debug): the key is masked in those lines."""
    record = logging.LogRecord("uvicorn.error", logging.DEBUG, __file__, 1, "< %s: %s",
                               (name, value), None)
    line = json.loads(JsonFormatter().format(record))
    assert line["msg"] == f"< {name}: {shown}"


# -- Origin, before the upgrade -----------------------------------------------------------
@pytest.mark.parametrize("origin", [
    "http://testserver",  # the test client's Host: the server's own origin
    "HTTP://TestServer:80",  # the same, spelled otherwise
    ALLOWED, ALLOWED + "/",  # RODFORCE_CORS_ORIGINS
])
def test_own_and_allowed_origins_open_the_stream(keyed, origin):
    with keyed.websocket_connect("/v1/stream", headers={"Origin": origin},
                                 subprotocols=["rodforce", "key." + KEY]) as ws:
        assert ws.accepted_subprotocol == "rodforce"


@pytest.mark.parametrize("origin", [
    "https://evil.example", "http://testserver:8080", "https://testserver", "null",
    "http://viewer.example",  # the allowed one is https
    "http://[::1", "http://testserver:port",
])
def test_a_foreign_origin_is_refused_with_403(keyed, client, origin):
    """Refused before the key is looked at (the right key does not help), and on a server
    without a key or an allow-list too."""
    for app, extra in ((keyed, ["rodforce", "key." + KEY]), (client, ["rodforce"])):
        with pytest.raises(WebSocketDenialResponse) as info:
            with app.websocket_connect("/v1/stream", headers={"Origin": origin},
                                       subprotocols=extra):
                pass  # pragma: no cover - never accepted
        denial = info.value
        assert denial.status_code == 403
        body = denial.json()
        assert body["error"] == "forbidden_origin" and fields_of(body) == ["Origin"]
        assert "RODFORCE_CORS_ORIGINS" in body["message"]
        assert denial.headers["x-request-id"] == body["request_id"]


@pytest.mark.parametrize("origin, host, scheme, allowed, ok", [
    ("http://127.0.0.1:8000", "127.0.0.1:8000", "ws", (), True),
    ("https://rodforce.hospital", "rodforce.hospital", "wss", (), True),  # default ports
    ("https://rodforce.hospital", "rodforce.hospital:443", "wss", (), True),
    ("http://rodforce.hospital", "rodforce.hospital", "wss", (), False),  # scheme
    ("https://rodforce.hospital", "rodforce.hospital", "ws", (), False),  # TLS proxy, untrusted
    ("http://[::1]:8000", "[::1]:8000", "ws", (), True),
    ("http://localhost:8000", "127.0.0.1:8000", "ws", (), False),  # another name is another origin
    ("http://127.0.0.1:8000", None, "ws", (), False),  # no Host
    ("http://127.0.0.1:9000", "127.0.0.1:8000", "ws", ("http://127.0.0.1:9000",), True),
    ("https://any.example", "127.0.0.1:8000", "ws", ("*",), True),
    ("null", "127.0.0.1:8000", "ws", (), False),
])
def test_origin_rules(origin, host, scheme, allowed, ok):
    assert origin_allowed(origin, host, scheme, allowed) is ok


# -- streams open at once -----------------------------------------------------------------
def test_streams_beyond_the_cap_are_closed_1013_and_slots_come_back(client, request_body,
                                                                    monkeypatch):
    """With RODFORCE_MAX_STREAMS=1 a second stream is accepted and closed at once with 1013
    and a reason in words; every way a stream ends gives its slot back."""
    svc = client.app.state.service
    monkeypatch.setattr(svc, "settings", dataclasses.replace(svc.settings, max_streams=1))
    settings, frames = _split(request_body)
    assert svc.open_streams == 0
    with client.websocket_connect("/v1/stream") as first:
        _open(first, settings)
        assert svc.open_streams == 1
        with client.websocket_connect("/v1/stream", subprotocols=["rodforce"]) as second:
            assert second.accepted_subprotocol == "rodforce"  # accepted, so a browser
            error, closed = _error_then_close(second)          # sees the reason
        assert closed.code == 1013
        assert closed.reason == ("streams: all 1 streams this service allows are open "
                                 "(RODFORCE_MAX_STREAMS); try again later")
        assert error["error"] == "too_many_streams" and error["message"] == closed.reason
        assert svc.open_streams == 1  # the refused one took no slot
        first.send_json({"type": "end"})
        assert first.receive_json()["type"] == "tracks"
        assert _closed(first).code == 1000
    assert svc.open_streams == 0

    def bad_settings(ws):
        ws.send_json({"settings": {}})
        _error_then_close(ws)

    def bad_json(ws):
        _open(ws, settings)
        ws.send_text("not json")
        _error_then_close(ws)

    def leaves_mid_solve(ws):
        _open(ws, settings)
        ws.send_json(frames[0])

    def leaves_before_settings(ws):
        pass

    for ending in (bad_settings, bad_json, leaves_mid_solve, leaves_before_settings):
        with client.websocket_connect("/v1/stream") as ws:
            ending(ws)
        assert svc.open_streams == 0, ending.__name__
    with client.websocket_connect("/v1/stream") as ws:  # the one slot is free
        _open(ws, settings)


def test_max_streams_setting():
    assert Settings().max_streams == 64
    assert Settings.from_env({"RODFORCE_MAX_STREAMS": "3"}).max_streams == 3
    for value in ("0", "-1", "many"):
        with pytest.raises(ValueError, match="RODFORCE_MAX_STREAMS"):
            Settings.from_env({"RODFORCE_MAX_STREAMS": value})


@pytest.mark.parametrize("key", ["has space", "comma,key", "ключ", "tab\t", "key\n",
                                 "a/b", "a+b=", 'quote"'])
def test_a_key_a_browser_cannot_send_is_refused_at_start(key):
    with pytest.raises(ValueError, match="RODFORCE_API_KEY: may contain only letters, "
                                         "digits and - . _ ~") as info:
        Settings.from_env({"RODFORCE_API_KEY": key})
    assert key not in str(info.value)  # where the bad character is, not the key


# -- frame ids ----------------------------------------------------------------------------
def test_a_frame_id_over_128_characters_is_that_frames_error(client, request_body):
    settings, frames = _split(request_body)
    long_id = "x" * 129
    with client.websocket_connect("/v1/stream") as ws:
        _open(ws, settings)
        ws.send_json({**frames[0], "id": "y" * 128})  # at the cap: fine
        first = ws.receive_json()
        ws.send_json({**frames[1], "id": long_id})
        second = ws.receive_json()
        ws.send_json({**frames[2], "id": 10 ** 130})  # an integer id, by its digits
        third = ws.receive_json()
        ws.send_json(frames[3])  # the stream goes on
        fourth = ws.receive_json()
        ws.send_json({"type": "end"})
        tracks = ws.receive_json()
        assert _closed(ws).code == 1000
    assert first["id"] == "y" * 128 and first["forces"]
    for reply, index in ((second, 1), (third, 2)):
        assert reply["type"] == "frame" and reply["index"] == index
        assert reply["id"] is None  # not echoed
        assert reply["t_s"] == frames[index]["t_s"]
        err = reply["error"]
        assert err["error"] == "invalid_request" and fields_of(err) == ["frame.id"]
        assert err["errors"][0]["type"] == "string_too_long"
        assert err["message"].startswith("frame.id: at most 128 characters, got 1")
        assert err["request_id"]
    assert fourth["index"] == 3 and fourth["id"] == frames[3]["id"] and fourth["forces"]
    assert tracks["frames_failed"] == 2 and tracks["frames_solved"] == 2
    assert long_id not in json.dumps(tracks)


def test_a_skipped_long_id_is_named_by_its_index():
    async def scenario():
        latest = Latest()
        latest.put(0, stream_mod.refuse_long_id(0, {"id": "z" * 500}))
        latest.put(1, {"id": "ok"})
        assert (await latest.take())[2] == Skipped(1, (0,))

    _run(scenario())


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
