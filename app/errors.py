"""Error replies: every 4xx/5xx body names the field and the problem.

Body (``app.schemas.ErrorResponse``)::

    {"error": "invalid_request",
     "message": "centerline.points[3][1]: Input should be a finite number",
     "errors": [{"field": "centerline.points[3][1]", "message": "...", "type": "finite_number"}],
     "request_id": "6f1c..."}
"""

from __future__ import annotations

from collections.abc import Sequence

from fastapi.responses import JSONResponse
from pydantic import ValidationError

from rodforce.app.messages import field_errors, join_field, loc_to_field, one_line  # noqa: F401
from rodforce.errors import InputError, LimitExceeded

# pydantic puts the member type of a union into the location: drop it.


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


def invalid(errors: list[dict], error: str = "invalid_request", status: int = 422) -> ApiError:
    """An :class:`ApiError` whose message lists the fields and problems."""
    return ApiError(status, error, one_line(errors), errors)


def from_input_error(exc: InputError, prefix: str = "") -> ApiError:
    """A :class:`rodforce.errors.InputError` of the solver or the simulator as a 422;
    a :class:`~rodforce.errors.LimitExceeded` names the server setting to change."""
    if isinstance(exc, LimitExceeded):
        return too_large(join_field(prefix, exc.field), exc.count, exc.noun, exc.limit,
                         exc.setting.upper(), exc.hint)
    return invalid([{"field": join_field(prefix, exc.field), "message": exc.problem,
                     "type": "value_error"}])


FRAME_INPUT_ERRORS = (ValidationError, InputError)
"""What reading one frame of a batch or a sequence raises for bad input (besides an
:class:`ApiError` for a server limit): :func:`frame_error` words it."""


def frame_error(exc: Exception, prefix: str) -> ApiError:
    """The error entry of one frame of a batch or a sequence whose input was refused:
    pydantic's field errors, the solver's :class:`InputError` or a limit's
    :class:`ApiError`, each field prefixed with ``prefix`` (``frames[i]``)."""
    if isinstance(exc, ApiError):
        return exc
    if isinstance(exc, ValidationError):
        return invalid(field_errors(exc.errors(), prefix))
    return from_input_error(exc, prefix)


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
