"""Error messages of the request schemas as ``{"field", "message", "type"}`` entries, and
the solver's warnings in the request's terms (:func:`in_request_terms`).

Shared by the HTTP error replies (:mod:`rodforce.app.errors`), the replies
(:mod:`rodforce.app.render`) and the command line, so all say the same words; no web
framework is needed to use it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

from rodforce.app.schemas import MISSING
from rodforce.errors import InputError
from rodforce.solver.methods.input_checks import CHECK_STIFFNESS_AND_UNITS, PIXELS_TO_MM

# pydantic puts the member type of a union into the location: drop it.
_TYPE_TAG_RE = re.compile(r"^(float|int|str|bool|none|.*\[.*\]|function-.*|tagged-union.*)$")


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


def join_field(prefix: str, field: str) -> str:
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
    if typ == "missing" and tuple(p for p in loc if p != "body") in MISSING:
        return MISSING[tuple(p for p in loc if p != "body")]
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
        out.append({"field": join_field(prefix, field) or "body", "message": msg,
                    "type": str(err.get("type", "value_error"))})
    return out


def one_line(errors: list[dict]) -> str:
    """``"field: message; ..."`` for the first three entries (the HTTP ``message``)."""
    first = "; ".join(f"{e['field']}: {e['message']}" if e["field"] else e["message"]
                      for e in errors[:3])
    return first + (f" (and {len(errors) - 3} more)" if len(errors) > 3 else "")


REQUEST_HINTS = {
    PIXELS_TO_MM: "set units 'px' and pixel_spacing_mm",
    CHECK_STIFFNESS_AND_UNITS: "check instrument.bending_stiffness_Nmm2 and centerline.units",
}
"""The solver's advice (:mod:`rodforce.solver.methods.input_checks`) -> the request fields
that act on it: a request can say its points are pixels (``centerline.units``,
``pixel_spacing_mm``), a library caller cannot."""


def in_request_terms(warning: str) -> str:
    """A solver warning as the HTTP and CLI replies word it: the solver's advice replaced by
    the request fields of :data:`REQUEST_HINTS`."""
    for solver_words, request_words in REQUEST_HINTS.items():
        warning = warning.replace(solver_words, request_words)
    return warning
