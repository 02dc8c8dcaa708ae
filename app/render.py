"""Render a solver :class:`rodforce.solver.problem.Result` as the response JSON."""

from __future__ import annotations

from rodforce.app.schemas import EstimateResponse
from rodforce.solver.problem import Result


def estimate_response(result: Result) -> dict:
    """The validated response body as a JSON-able dict."""
    return EstimateResponse.model_validate(result.to_dict()).model_dump(mode="json")
