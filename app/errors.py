"""Error replies: every 4xx/5xx body names the field and the problem.

Body (``app.schemas.ErrorResponse``)::

    {"error": "invalid_request",
     "message": "centerline.points[3][1]: Input should be a finite number",
     "errors": [{"field": "centerline.points[3][1]", "message": "...", "type": "finite_number"}],
     "request_id": "6f1c..."}
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

from fastapi.responses import JSONResponse

from rodforce.errors import InputError, LimitExceeded

# pydantic puts the member type of a union into the location: drop it.
_TYPE_TAG_RE = re.compile(r"^(float|int|str|bool|none|.*\[.*\]|function-.*|tagged-union.*)$")


class ApiError(Exception):
    """An error reply: HTTP ``status`` with an :class:`ErrorResponse` body."""

    def __init__(
        self,
        status: int,
        error: str,
        message: str,
        errors: Sequence[dict] | None = None,
        headers: dict[str, str] | None = None,
    ):
        super().__init__(message)
        self.status = status
        self.error = error
        self.message = message
        self.errors = list(errors) if errors else []
        self.headers = headers or {}

    def body(self, request_id: str | None = None) -> dict:
        return {
            "error": self.error,
            "message": self.message,
            "errors": self.errors,
            "request_id": request_id,
        }

    def response(self, request_id: str | None = None) -> JSONResponse:
        return JSONResponse(self.body(request_id), status_code=self.status, headers=self.headers)


def loc_to_field(loc: Iterable) -> str:
    """``("body", "centerline", "points", 3, 1)`` -> ``"centerline.points[3][1]"``."""
    out = ""
    for part in loc:
        if part == "body" and out == "":
            continue
        if isinstance(part, int):
            out += f"[{part}]"
        elif isinstance(part, str) and _TYPE_TAG_RE.match(part):
            continue
        else:
            out += ("." if out else "") + str(part)
    return out


def _join(prefix: str, field: str) -> str:
    if not prefix:
        return field
    if not field:
        return prefix
    return prefix + ("" if field.startswith("[") else ".") + field


def _describe(err: dict) -> tuple[str, str]:
    """(field, message) for one pydantic / FastAPI error dict."""
    loc = tuple(err.get("loc", ()))
    typ = err.get("type", "")
    msg = str(err.get("msg", "")).removeprefix("Value error, ")
    if typ == "json_invalid":
        pos = loc[1] if len(loc) > 1 else None
        detail = (err.get("ctx") or {}).get("error", "")
        where = f" at character {pos}" if isinstance(pos, int) else ""
        return "body", f"malformed JSON{where}: {detail}".rstrip(": ")
    field = loc_to_field(loc)
    if typ == "missing" and field == "":
        return "", "a JSON object is required (Content-Type: application/json)"
    if typ in ("model_attributes_type", "dict_type", "model_type") and field == "":
        return "", "must be a JSON object (send Content-Type: application/json)"
    if typ == "extra_forbidden":
        return field, "unknown field (not part of the schema)"
    own = (err.get("ctx") or {}).get("error")
    if isinstance(own, InputError):
        # Our validators name the full path themselves (``InputError.field``).
        return own.field, own.problem
    return field, msg


def _most_specific(errors: list[dict]) -> list[dict]:
    """For a union, pydantic reports one error per member: keep the deepest."""
    best: dict[tuple, dict] = {}
    order: list[tuple] = []
    for err in errors:
        loc = tuple(err.get("loc", ()))
        tag = next((i for i, p in enumerate(loc) if isinstance(p, str) and _TYPE_TAG_RE.match(p)),
                   None)
        key = loc[:tag] if tag is not None else loc + ("#", len(order))
        if key not in best:
            order.append(key)
            best[key] = err
        elif len(loc) > len(best[key].get("loc", ())):
            best[key] = err
    return [best[k] for k in order]


def field_errors(errors: Sequence[dict], prefix: str = "") -> list[dict]:
    """Pydantic/FastAPI error dicts as ``[{"field", "message", "type"}]``."""
    out = []
    for err in _most_specific(list(errors)):
        field, msg = _describe(err)
        out.append({"field": _join(prefix, field) or "body", "message": msg,
                    "type": str(err.get("type", "value_error"))})
    return out


def invalid(errors: list[dict], error: str = "invalid_request", status: int = 422) -> ApiError:
    """An :class:`ApiError` whose message lists the fields and problems."""
    first = "; ".join(f"{e['field']}: {e['message']}" if e["field"] else e["message"]
                      for e in errors[:3])
    more = f" (and {len(errors) - 3} more)" if len(errors) > 3 else ""
    return ApiError(status, error, first + more, errors)


def from_input_error(exc: InputError, prefix: str = "") -> ApiError:
    """A :class:`rodforce.errors.InputError` of the solver or the simulator as a 422;
    a :class:`~rodforce.errors.LimitExceeded` names the server setting to change."""
    if isinstance(exc, LimitExceeded):
        return too_large(_join(prefix, exc.field), exc.count, exc.noun, exc.limit,
                         exc.setting.upper(), exc.hint)
    return invalid([{"field": _join(prefix, exc.field), "message": exc.problem,
                     "type": "value_error"}])


def too_large(field: str, count: int, noun: str, limit: int, setting: str,
              hint: str = "") -> ApiError:
    """422 for a size above a server limit, naming the field and the setting."""
    tail = f"; {hint}" if hint else ""
    return invalid([{
        "field": field,
        "message": f"{count} {noun} exceed the server limit of {limit} (RODFORCE_{setting})"
                   f"{tail}",
        "type": "limit_exceeded",
    }])
