"""JSON-lines logging to stderr (one object per line, for the hospital's log collector).

Request lines carry the request id, method, path, status, timings and the frame
size (node count), never coordinates or any other content of a request body. The
credentials in headers are masked even where a library logs headers at debug level.
"""

from __future__ import annotations

import json
import logging
import re
import sys
import time

LOGGER_NAME = "rodforce"
_RESERVED = set(vars(logging.LogRecord("", 0, "", 0, "", (), None))) | {
    "message", "asctime", "color_message"}  # uvicorn's ANSI-coloured duplicate
# At debug level the ``websockets`` library, which uvicorn hands its ``uvicorn.error``
# logger, logs every handshake header as ``"< %s: %s"`` (``"> %s: %s"`` for the reply):
# the API key among them, as ``X-API-Key`` or as a browser's subprotocol ``key.<key>``.
_HEADER_LINES = ("< %s: %s", "> %s: %s")
_SECRET_HEADERS = frozenset({"x-api-key", "authorization", "proxy-authorization", "cookie"})
_KEY_PROTOCOL = re.compile(r"(?<![^\s,])key\.[^\s,]*")
MASK = "[redacted]"


def _message(record: logging.LogRecord) -> str:
    """The record's message, with the value of a credential header masked."""
    args = record.args
    if record.msg in _HEADER_LINES and isinstance(args, tuple) and len(args) == 2:
        name, value = str(args[0]).lower(), str(args[1])
        if name in _SECRET_HEADERS:
            return record.msg % (args[0], MASK)
        if name == "sec-websocket-protocol":
            return record.msg % (args[0], _KEY_PROTOCOL.sub("key." + MASK, value))
    return record.getMessage()


class JsonFormatter(logging.Formatter):
    """Format a record as one JSON object; ``extra={...}`` keys become fields."""

    def format(self, record: logging.LogRecord) -> str:
        out = {
            "ts": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": _message(record),
        }
        for k, v in vars(record).items():
            if k not in _RESERVED and not k.startswith("_"):
                out[k] = v
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str, allow_nan=True)


def logging_config(level: str = "info") -> dict:
    """A :func:`logging.config.dictConfig` dict: rodforce and uvicorn loggers as JSON.

    uvicorn's own access log is turned off by the runner (the service writes its own
    request lines, with the request id), so only its start-up and error lines remain.
    """
    lvl = level.upper()
    handler = {"class": "logging.StreamHandler", "formatter": "json", "stream": "ext://sys.stderr"}
    return {
        "version": 1,
        "disable_existing_loggers": False,
        "formatters": {"json": {"()": JsonFormatter}},
        "handlers": {"json": handler},
        "loggers": {
            LOGGER_NAME: {"handlers": ["json"], "level": lvl, "propagate": False},
            "uvicorn": {"handlers": ["json"], "level": lvl, "propagate": False},
            "uvicorn.error": {"handlers": ["json"], "level": lvl, "propagate": False},
            "uvicorn.access": {"handlers": ["json"], "level": "WARNING", "propagate": False},
            # Python warnings (numpy's RuntimeWarning, a solver's UserWarning), once
            # logging.captureWarnings(True) routes them here: JSON lines too, so the
            # log collector never sees a plain-text line.
            "py.warnings": {"handlers": ["json"], "level": "WARNING", "propagate": False},
        },
    }


def get_logger() -> logging.Logger:
    """The service logger; gets a JSON stderr handler if nothing configured one."""
    log = logging.getLogger(LOGGER_NAME)
    if not log.handlers:
        h = logging.StreamHandler(sys.stderr)
        h.setFormatter(JsonFormatter())
        log.addHandler(h)
        log.propagate = False
        if log.level == logging.NOTSET:
            log.setLevel(logging.INFO)
    return log
