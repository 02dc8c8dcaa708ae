"""Render a solver :class:`rodforce.solver.problem.Result` as the response JSON."""

from __future__ import annotations

from rodforce.app.messages import in_request_terms
from rodforce.app.schemas import EstimateResponse
from rodforce.solver.problem import Result


def estimate_response(result: Result) -> dict:
    """The validated response body as a JSON-able dict, its warnings in the request's terms
    (every reply of a frame, HTTP or CLI, is rendered here)."""
    body = EstimateResponse.model_validate(result.to_dict()).model_dump(mode="json")
    body["warnings"] = [in_request_terms(w) for w in body["warnings"]]
    return body
