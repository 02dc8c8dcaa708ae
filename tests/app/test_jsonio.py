"""Cheap JSON (app.jsonio, issue 23): orjson reads the bodies and writes the estimate reply,
with the same objects and bytes as before."""

from __future__ import annotations

import json

import pydantic_core
import pytest

from rodforce.app import jsonio
from rodforce.app.schemas import EstimateResponse

SAME_AS_JSON_LOADS = [
    b'{"a": [1, 2.5, -0.0, 1e-400, 1E5, true, null], "b": "\\u00e9\xc3\xa9"}',
    b'{"a": 1, "a": 2}',
    b"123456789012345678901234567890",  # orjson alone: a float
    b'{"n": -9223372036854775809}',
    b"[18446744073709551616, 1]",
    b"9223372036854775807",
    b"[NaN, Infinity, -Infinity]",  # orjson alone: refused
    b"[1e999, -1e999]",
    b"\xef\xbb\xbf{}",
    '{"a": 1}'.encode("utf-16"),
    b'"\\ud800"',
    b"  {}  ",
]


@pytest.mark.parametrize("body", SAME_AS_JSON_LOADS)
def test_loads_gives_what_json_loads_gives(body):
    got, want = jsonio.loads(body), json.loads(body)
    assert repr(got) == repr(want)
    assert type(got) is type(want)


@pytest.mark.parametrize("body", [b'{"centerline": ', b"[1, 2,]", b"{}x", b'"a\x01"', b"01",
                                  b"\xff\xfe\xfa", b"[" * 5000 + b"]" * 5000])
def test_loads_raises_what_json_loads_raises(body):
    with pytest.raises(Exception) as want:
        json.loads(body)
    with pytest.raises(Exception) as got:
        jsonio.loads(body)
    assert type(got.value) is type(want.value)
    assert str(got.value) == str(want.value)


def test_the_estimate_body_is_read_by_jsonio(client, known, monkeypatch):
    calls = []

    def spy(body):
        calls.append(len(body))
        return json.loads(body)

    monkeypatch.setattr(jsonio, "loads", spy)
    r = client.post("/v1/estimate", json=known)
    assert r.status_code == 200, r.text
    assert calls == [len(r.request.content)]


def test_the_estimate_reply_is_the_pydantic_rendering(client, known):
    """Every field of EstimateResponse, and the bytes pydantic's serializer writes (what
    FastAPI sent through the response_model before)."""
    r = client.post("/v1/estimate", json=known)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/json"
    reply = r.json()
    assert EstimateResponse.model_validate(reply).model_dump(mode="json") == reply
    assert r.content == pydantic_core.to_json(reply)


def test_json_reply_writes_what_orjson_cannot_with_pydantic():
    r = jsonio.json_reply({"big": 2**70, "keys": {1: "a"}, "nan": float("nan")})
    assert json.loads(r.body) == {"big": 2**70, "keys": {"1": "a"}, "nan": None}
    assert json.loads(jsonio.json_reply({"nan": float("nan")}).body) == {"nan": None}


@pytest.mark.parametrize("value, finite", [
    ([1.0, 2, True], True), ([1e308, 1e308], True), ([1.0, float("nan")], False),
    ([float("inf"), -float("inf")], False), ({"a": [[1.0, None, "x"]]}, True),
    ({"a": [[1.0, None, float("-inf")]]}, False), ([10**400, 1.0], True),
    ((1.0, float("nan")), False), ([[1e308], [1e308]], True), ([], True),
])
def test_all_finite(value, finite):
    from rodforce.app.service import all_finite

    assert all_finite(value) is finite
