"""JSON in and out of the HTTP service at little cost (orjson; issue 23).

Requests: the ``/v1`` routes are :class:`FastJSONRoute`, which has FastAPI read a body
with :func:`loads` instead of ``json.loads``. :func:`loads` returns the very object
``json.loads`` would, so validation and every error reply (422 naming the field,
malformed JSON, ``NaN`` tokens) are unchanged.

Replies: :func:`json_reply` writes a body that is already the validated reply (the dict
:func:`rodforce.app.render.estimate_response` built) as it is, instead of FastAPI
validating it a second time through the route's ``response_model``, which then only
documents the reply. orjson writes the same bytes as pydantic's JSON serializer, which
FastAPI used before (shortest round-trip floats, UTF-8, no spaces).
"""

from __future__ import annotations

import json
from typing import Any

import orjson
import pydantic_core
from fastapi import Request, Response
from fastapi.routing import APIRoute

# orjson reads an integer beyond 64 bits as a float; json.loads keeps it an int. Such an
# integer has at least 19 digits: bytes.translate maps every digit to "0" and anything
# else to " " (in C, 25 µs for a 12 kB body, where a regular expression takes 200 µs).
_DIGITS = bytes(0x30 if 0x30 <= b <= 0x39 else 0x20 for b in range(256))
_LONG_NUMBER = b"0" * 19


def loads(body: bytes) -> Any:
    """``json.loads(body)``: the same object, about three times faster.

    orjson parses the body unless it has a run of 19 or more digits (a number orjson
    would read differently, or one of 19 digits that is fine: the standard library
    then reads it, at its own speed). A body orjson refuses goes to ``json.loads`` too,
    which accepts some of those bodies (``NaN``, ``Infinity``, ``1e999`` as inf, a UTF-8
    byte-order mark, UTF-16, lone surrogates) and raises its own error on the others,
    as before.
    """
    if _LONG_NUMBER not in body.translate(_DIGITS):
        try:
            return orjson.loads(body)
        except orjson.JSONDecodeError:
            pass
    return json.loads(body)


class _Request(Request):
    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            self._json = loads(await self.body())
        return self._json


class FastJSONRoute(APIRoute):
    """An :class:`~fastapi.routing.APIRoute` whose JSON body is read by :func:`loads`."""

    def get_route_handler(self):
        handler = super().get_route_handler()

        async def route_handler(request: Request) -> Response:
            return await handler(_Request(request.scope, request.receive))

        return route_handler


def reply_bytes(body: Any) -> bytes:
    """``body`` (JSON-able: dicts, lists, str, int, float, bool, None) as JSON, not
    validated again. A non-finite float would be written as null, as pydantic writes it;
    the estimate routes never send one (:func:`rodforce.app.service.all_finite`). A value
    orjson does not write (an integer beyond 64 bits, a key that is not a string) is
    written by pydantic instead."""
    try:
        return orjson.dumps(body)
    except orjson.JSONEncodeError:
        return pydantic_core.to_json(body, inf_nan_mode="null")


def json_reply(body: Any, status_code: int = 200) -> Response:
    """``body`` as an ``application/json`` reply (:func:`reply_bytes`; bytes are sent as
    they are)."""
    content = body if isinstance(body, bytes) else reply_bytes(body)
    return Response(content, status_code=status_code, media_type="application/json")
