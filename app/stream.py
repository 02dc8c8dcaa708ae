"""``/v1/stream``: a WebSocket of live frames, each solved causally as it arrives.

The protocol (JSON text messages; binary messages are read as UTF-8 JSON too):

1. The handshake (checked by :mod:`rodforce.app.middleware` before the upgrade): an
   ``Origin`` must be the server's own or one of ``RODFORCE_CORS_ORIGINS`` (HTTP 403
   otherwise; a client that sends none is not a browser, and passes); the API key, when
   the server sets one, comes as ``X-API-Key`` or, as a browser can send it, as the
   subprotocol ``key.<API key>`` beside ``rodforce`` (HTTP 401 when missing or wrong).
   ``rodforce``, when offered, is the subprotocol selected. A service that is not ready,
   or that has ``RODFORCE_MAX_STREAMS`` streams open already, accepts and closes at once
   with 1013 (try again later).
2. The client's first message is ``{"settings": {...}}``: the shared part of a
   ``POST /v1/estimate/sequence`` request (:class:`~.sequence_schemas.SequenceSettings`,
   with ``tracking``). The server answers ``{"type": "ready", ...}``, or, for invalid
   settings, ``{"type": "error", "error": <error body>}`` and close 1008 whose reason
   names the field (the words of the HTTP 422).
3. Then one message per frame, ``{"id"?, "t_s"?, "centerline": {...}}`` (``"type":
   "frame"`` may be given). Each solved frame gets one reply ``{"type": "frame", ...}``:
   the frame's entry of a sequence reply (``index``, the frame's number as received
   from 0; ``id``; ``t_s``; forces with ``track_id``; or ``error`` for a bad frame, an
   ``id`` over 128 characters included, after which the stream goes on) plus
   ``skipped_count``, the frames dropped since the last reply, and ``skipped``, the
   names of the last 100 of them. One frame is solved at a time, off the event loop; a
   frame that arrives while
   another is being solved waits, and a newer one replaces it (the replaced one is
   *skipped*): a client that sends faster than the server solves gets the newest frames,
   never a growing backlog.
4. ``{"type": "end"}``: the waiting frame (if any) is still solved, then the server sends
   ``{"type": "tracks", "tracks": [...], ...}`` and closes 1000.

Close codes: 1000 after ``end``; 1001 idle (no message for ``RODFORCE_STREAM_IDLE_S``,
after a ``tracks`` message) or shutting down; 1003 a message that is not a JSON object;
1008 invalid settings, an unknown message ``type`` or more than
``RODFORCE_STREAM_MAX_FRAMES`` frames (after ``tracks``); 1009 a message larger than
``RODFORCE_STREAM_MAX_MESSAGE_BYTES``; 1011 an internal error; 1013 not ready, or too many
streams open. A close
for a failure follows an ``error`` message with the full error body (as an HTTP error
reply's); the close reason is its message, cut to the 123 bytes a close frame can carry.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter, WebSocket
from pydantic import ValidationError

from rodforce.app import errors
from rodforce.app.errors import ApiError
from rodforce.app.middleware import SUBPROTOCOL
from rodforce.app.sequence_schemas import SequenceSettings
from rodforce.app.sequences import StreamRun, frame_base
from rodforce.errors import InputError
from rodforce.tracking import MAX_ID_CHARS

stream = APIRouter(tags=["estimate"])

# Close codes (RFC 6455, section 7.4.1; 1013 from the IANA registry).
NORMAL, GOING_AWAY, UNSUPPORTED, POLICY, TOO_BIG, INTERNAL, TRY_LATER = (
    1000, 1001, 1003, 1008, 1009, 1011, 1013)
MAX_REASON_BYTES = 123  # a close frame's payload is 125 bytes, 2 of them the code
FRAME_TYPES = (None, "frame")
# Names of skipped frames listed in one reply; beyond them only the count (the skipped
# frames between two replies are consecutive, so the count and the index say which).
MAX_SKIPPED_NAMES = 100


def close_reason(text: str) -> str:
    """``text`` cut to fit a close frame (at most 123 bytes of UTF-8)."""
    raw = text.encode("utf-8")
    if len(raw) <= MAX_REASON_BYTES:
        return text
    return raw[:MAX_REASON_BYTES - 3].decode("utf-8", errors="ignore") + "..."


def frame_name(index: int, raw: Any) -> str | int:
    """How a frame is named in ``skipped``: its ``id``, else its index."""
    fid = frame_base(index, raw)["id"]
    return index if fid is None else fid


@dataclass(frozen=True)
class Refused:
    """A frame answered without a solve (an ``id`` over the cap): its reply entry.

    It waits in :class:`Latest` like any frame so that replies stay in ``index`` order;
    not being a dict, it is named by its index if skipped (never by the long id).
    """

    entry: dict


def refuse_long_id(index: int, msg: dict) -> Refused | None:
    """The refusal of a frame whose ``id`` is longer than :data:`MAX_ID_CHARS` (an
    integer id by its digits), else None."""
    fid = msg.get("id")
    if type(fid) not in (str, int) or len(str(fid)) <= MAX_ID_CHARS:
        return None
    err = errors.invalid([{
        "field": "frame.id",
        "message": f"at most {MAX_ID_CHARS} characters, got {len(str(fid))}",
        "type": "string_too_long"}])
    base = {**frame_base(index, msg), "id": None}  # not echoed: that is what the cap is for
    return Refused({**base, "error": err.body(None)})


@dataclass(frozen=True)
class Skipped:
    """The frames skipped between two replies: how many, and the names of the last
    :data:`MAX_SKIPPED_NAMES` (ids, or indices for frames without one)."""

    count: int = 0
    names: tuple[str | int, ...] = ()

    def reply(self) -> dict:
        """The reply's ``skipped`` and ``skipped_count``."""
        return {"skipped": list(self.names), "skipped_count": self.count}


@dataclass
class Stop:
    """How the stream ends: close ``code`` with ``reason``; ``finish``: solve the waiting
    frame and send the ``tracks`` first; ``error``: the body of the ``error`` message sent
    before closing (none for a normal end)."""

    code: int
    reason: str
    finish: bool = False
    why: str = "end"
    error: ApiError | None = None


def _protocol_error(code: int, field_: str, message: str, kind: str) -> Stop:
    err = errors.invalid([{"field": field_, "message": message, "type": kind}],
                         error="stream_error")
    return Stop(code, err.message, error=err)


class Latest:
    """The frame waiting to be solved: only the newest is kept.

    ``put`` replaces a waiting frame (the replaced one is counted as skipped); ``take``
    waits for a frame and returns it with the frames skipped since the previous take.
    After ``close`` the waiting frame is still handed out if ``drain``, then ``take``
    returns None. However fast a client sends, what is held is bounded: one frame, a
    count and :data:`MAX_SKIPPED_NAMES` names.
    """

    def __init__(self) -> None:
        self._item: tuple[int, Any] | None = None
        self._names: deque[str | int] = deque(maxlen=MAX_SKIPPED_NAMES)
        self._count = 0
        self._wake = asyncio.Event()
        self._closed = False
        self.busy = False  # a taken frame is being solved
        self.skipped_total = 0

    def put(self, index: int, raw: Any) -> None:
        if self._item is not None:
            self._drop()
        self._item = (index, raw)
        self._wake.set()

    def _drop(self) -> None:
        index, raw = self._item
        self._names.append(frame_name(index, raw))
        self._count += 1
        self.skipped_total += 1
        self._item = None

    def _skipped(self) -> Skipped:
        out = Skipped(self._count, tuple(self._names))
        self._names.clear()
        self._count = 0
        return out

    @property
    def waiting(self) -> bool:
        return self._item is not None

    async def take(self) -> tuple[int, Any, Skipped] | None:
        """``(index, raw frame, skipped)``, or None once closed."""
        self.busy = False
        while self._item is None:
            if self._closed:
                return None
            self._wake.clear()
            await self._wake.wait()
        (index, raw), self._item = self._item, None
        self.busy = True
        return index, raw, self._skipped()

    def close(self, drain: bool = True) -> None:
        if not drain and self._item is not None:
            self._drop()
        self._closed = True
        self._wake.set()

    def leftover(self) -> Skipped:
        """Frames skipped after the last frame handed out (reported with ``tracks``)."""
        return self._skipped()


class _Gone(Exception):
    """The client closed the connection."""


@dataclass
class _Counts:
    received: int = 0
    solved: int = 0
    failed: int = 0


class Stream:
    """One ``/v1/stream`` connection."""

    def __init__(self, ws: WebSocket, svc) -> None:
        self.ws = ws
        self.svc = svc
        s = svc.settings
        self.idle_s = s.stream_idle_s
        self.max_bytes = s.stream_message_limit
        self.max_frames = s.stream_max_frames
        self.rid = ws.scope.get("rodforce", {}).get("request_id")
        self.run_: StreamRun | None = None
        self.latest = Latest()
        self.counts = _Counts()
        self.gone = False
        self.holds_slot = False  # counted in ``svc.open_streams``

    # ------------------------------------------------------------ messages

    async def _send(self, message: dict) -> bool:
        """Send a JSON message; False (and ``gone``) if the client has left."""
        if self.gone:
            return False
        text = json.dumps(message, allow_nan=False)  # a failure here is a bug, not a leave
        try:
            await self.ws.send_text(text)
        except Exception:  # WebSocketDisconnect, ClientDisconnected, a closed transport
            self.gone = True
            return False
        return True

    async def _receive(self) -> dict | Stop | None:
        """The next message as a dict, a :class:`Stop` for a bad one, None on idle.

        Raises _Gone when the client closed the connection."""
        try:
            msg = await asyncio.wait_for(self.ws.receive(), self.idle_s)
        except asyncio.TimeoutError:
            return None
        if msg["type"] == "websocket.disconnect":
            self.gone = True
            raise _Gone
        data = msg.get("text")
        if data is None:
            data = msg.get("bytes") or b""
            size = len(data)
        else:
            size = len(data) if len(data) * 4 <= self.max_bytes else len(data.encode("utf-8"))
        if size > self.max_bytes:
            self.svc.metrics.rejections.labels("body_too_large").inc()
            err = errors.invalid([{
                "field": "message",
                "message": f"{size} bytes: larger than the limit of {self.max_bytes} bytes "
                           "(RODFORCE_STREAM_MAX_MESSAGE_BYTES)",
                "type": "too_large"}], error="payload_too_large")
            return Stop(TOO_BIG, err.message, error=err)
        try:
            obj = json.loads(data)
        except json.JSONDecodeError as exc:
            return _protocol_error(UNSUPPORTED, "message",
                                   f"malformed JSON at character {exc.pos}: {exc.msg}",
                                   "json_invalid")
        except (ValueError, RecursionError) as exc:  # invalid UTF-8, too deep, huge ints
            return _protocol_error(UNSUPPORTED, "message",
                                   f"malformed JSON: {str(exc)[:80] or type(exc).__name__}",
                                   "json_invalid")
        if not isinstance(obj, dict):
            return _protocol_error(UNSUPPORTED, "message", "must be a JSON object",
                                   "model_type")
        return obj

    # ------------------------------------------------------------ the connection

    def _subprotocol(self) -> str | None:
        """``rodforce`` if the client offers it (a browser that offered subprotocols fails
        the handshake unless one is selected); never the ``key.…`` one, which would echo
        the key."""
        return SUBPROTOCOL if SUBPROTOCOL in (self.ws.scope.get("subprotocols") or ()) \
            else None

    def _take_slot(self) -> Stop | None:
        """Count this stream in ``svc.open_streams``; the 1013 Stop if all
        ``RODFORCE_MAX_STREAMS`` are taken. No await between the check and the count, so
        two handshakes on the event loop cannot both take the last slot."""
        cap = self.svc.settings.max_streams
        if self.svc.open_streams >= cap:
            self.svc.metrics.rejections.labels("too_many_streams").inc()
            err = ApiError(503, "too_many_streams",
                           f"streams: all {cap} streams this service allows are open "
                           "(RODFORCE_MAX_STREAMS); try again later",
                           headers={"Retry-After": str(self.svc.settings.retry_after_s)})
            return Stop(TRY_LATER, err.message, error=err)
        self.svc.open_streams += 1
        self.holds_slot = True
        return None

    def _release_slot(self) -> None:
        if self.holds_slot:
            self.holds_slot = False
            self.svc.open_streams -= 1

    async def serve(self) -> None:
        t0 = time.perf_counter()
        await self.ws.accept(subprotocol=self._subprotocol())
        stop: Stop | None = None
        try:
            # Released in the finally below, whatever ends the stream (a cancelled task
            # included): a leaked slot would lock clients out for the process's life.
            stop = self._take_slot() or await self._open()
            if stop is None:
                stop = await self._frames()
            await self._finish(stop)
        except _Gone:
            stop = None
        except Exception:  # a bug: close 1011 and log it, never a traceback to the client
            self.svc.log.exception("stream: internal error", extra={"request_id": self.rid})
            stop = Stop(INTERNAL, "internal error; see the server log",
                        error=ApiError(500, "internal_error",
                                       "internal error; see the server log"))
            with contextlib.suppress(Exception):
                await self._finish(stop)
        finally:
            self._release_slot()
            c = self.counts
            self.svc.log.info("stream", extra={
                "request_id": self.rid, "path": self.ws.scope.get("path"),
                "frames": c.received, "solved": c.solved, "failed": c.failed,
                "skipped": self.latest.skipped_total,
                "close_code": stop.code if stop else "client",
                "duration_ms": round((time.perf_counter() - t0) * 1e3, 2)})

    async def _finish(self, stop: Stop) -> None:
        if stop.finish and self.run_ is not None:
            await self._send({
                "type": "tracks", "tracks": self.run_.tracks(), "reason": stop.why,
                "frames_received": self.counts.received, "frames_solved": self.counts.solved,
                "frames_failed": self.counts.failed,
                "frames_skipped": self.latest.skipped_total,
                **self.latest.leftover().reply()})
        if stop.error is not None:
            await self._send({"type": "error", "error": stop.error.body(self.rid)})
        if not self.gone:
            with contextlib.suppress(Exception):
                await self.ws.close(stop.code, close_reason(stop.reason))

    async def _open(self) -> Stop | None:
        """Readiness and the settings message; the ``ready`` reply. A Stop if refused."""
        try:
            self.svc.require_ready()
        except ApiError as exc:
            return Stop(TRY_LATER, exc.message, error=exc)
        msg = await self._receive()
        if msg is None:
            return Stop(GOING_AWAY, f"idle: no settings message within {self.idle_s:g} s "
                        "(RODFORCE_STREAM_IDLE_S)")
        if isinstance(msg, Stop):
            return msg
        settings, stop = self._settings(msg)
        if stop is not None:
            return stop
        try:
            self.run_ = StreamRun(self.svc, settings)
        except InputError as exc:
            err = errors.from_input_error(exc, "settings")
            self.svc.metrics.rejections.labels("invalid").inc()
            return Stop(POLICY, err.message, error=err)
        tr = settings.tracking
        warnings = []
        if not tr.causal and "causal" in tr.model_fields_set:
            warnings.append("settings.tracking.causal: a stream is always causal (each frame "
                            "is solved from it and the earlier ones)")
        await self._send({
            "type": "ready", "stream_id": self.rid,
            "tracking": {"window_frames": tr.window_frames, "causal": True,
                         "max_drift_mm_per_frame": tr.max_drift_mm_per_frame,
                         "pool_magnitudes": tr.pool_magnitudes},
            "limits": {"max_frames": self.max_frames, "max_message_bytes": self.max_bytes,
                       "idle_s": self.idle_s},
            "warnings": warnings})
        if self.gone:
            raise _Gone
        return None

    def _settings(self, msg: dict) -> tuple[SequenceSettings | None, Stop | None]:
        extra = [k for k in msg if k not in ("settings", "type")]
        problems = [{"field": k, "message": "unknown field (the first message is "
                     '{"settings": {...}})', "type": "extra_forbidden"} for k in extra]
        if msg.get("type", "settings") != "settings":
            problems.append({"field": "type", "message": "the first message must be the "
                             'settings: {"settings": {...}}', "type": "value_error"})
        raw = msg.get("settings")
        if "settings" not in msg:
            problems.append({"field": "settings", "message": 'required: the first message is '
                             '{"settings": {...}}', "type": "missing"})
        elif not isinstance(raw, dict):
            problems.append({"field": "settings", "message": "must be a JSON object",
                             "type": "model_type"})
        settings = None
        if not problems:
            try:
                settings = SequenceSettings.model_validate(raw)
            except ValidationError as exc:
                problems = errors.field_errors(exc.errors(), "settings")
        if problems:
            self.svc.metrics.rejections.labels("invalid").inc()
            err = errors.invalid(problems)
            return None, Stop(POLICY, err.message, error=err)
        return settings, None

    async def _frames(self) -> Stop:
        """Receive and solve frames until the stream ends; how it ended."""
        receiver = asyncio.create_task(self._receive_loop())
        solver = asyncio.create_task(self._solve_loop())
        try:
            await asyncio.wait({receiver, solver}, return_when=asyncio.FIRST_COMPLETED)
            if not receiver.done():  # the solver stopped by itself: it says why
                receiver.cancel()
                with contextlib.suppress(asyncio.CancelledError, _Gone):
                    await receiver
                stop = solver.result()
                if stop is None:  # the client left while a reply was being sent
                    raise _Gone
                return stop
            stop = receiver.result()  # raises _Gone: the client left
            self.latest.close(drain=stop.finish)
            failed = await solver
            return failed or stop
        finally:
            for task in (receiver, solver):
                if not task.done():
                    task.cancel()
                    with contextlib.suppress(asyncio.CancelledError, Exception):
                        await task

    async def _receive_loop(self) -> Stop:
        while True:
            msg = await self._receive()
            if msg is None:
                if self.latest.busy or self.latest.waiting:
                    continue  # quiet while its frame is being solved: not idle
                return Stop(GOING_AWAY, f"idle: no message for {self.idle_s:g} s "
                            "(RODFORCE_STREAM_IDLE_S)", finish=True, why="idle")
            if isinstance(msg, Stop):
                return msg
            kind = msg.get("type")
            if kind == "end":
                return Stop(NORMAL, "end of stream", finish=True)
            if kind not in FRAME_TYPES:
                return _protocol_error(POLICY, "type", f"must be 'frame' or 'end', got "
                                       f"{str(kind)[:40]!r}", "value_error")
            if self.counts.received >= self.max_frames:
                return Stop(POLICY, f"frames: more than {self.max_frames} frames in one stream "
                            "(RODFORCE_STREAM_MAX_FRAMES); open a new stream",
                            finish=True, why="max_frames")
            if kind is not None:
                msg = {k: v for k, v in msg.items() if k != "type"}
            index = self.counts.received
            self.latest.put(index, refuse_long_id(index, msg) or msg)
            self.counts.received += 1

    async def _solve_loop(self) -> Stop | None:
        """Solve the newest waiting frame, reply, repeat. Returns None when the frames
        are done (or the client left), a Stop for a failure that ends the stream."""
        while (item := await self.latest.take()) is not None:
            index, raw, skipped = item
            if isinstance(raw, Refused):  # answered without a solve (an id over the cap)
                self.svc.metrics.frames.labels("sequence", "invalid").inc()
                entry = raw.entry
            else:
                try:
                    entry, _ = await self.svc.run("stream", self.run_.push, index, raw)
                except ApiError as exc:
                    if exc.error != "overloaded":  # the service is shutting down
                        return Stop(GOING_AWAY, exc.message, error=exc)
                    entry = {**frame_base(index, raw), "error": exc.body(self.rid)}
            if "error" in entry:
                self.counts.failed += 1
                entry["error"] = {**entry["error"], "request_id": self.rid}
            else:
                self.counts.solved += 1
            reply = {"type": "frame", **entry, **skipped.reply()}
            if not await self._send(reply):
                return None
        return None


@stream.websocket("/v1/stream", name="stream")
async def live_stream(websocket: WebSocket) -> None:
    """Frames of one instrument as they are acquired; see the module docstring."""
    await Stream(websocket, websocket.app.state.service).serve()
