"""API fuzzing with schemathesis against the app's own OpenAPI.

Every operation of ``/openapi.json`` gets schema-valid and schema-violating requests
(examples, coverage and fuzzing phases; a fixed seed and a bounded number of examples,
so the run is reproducible and takes well under a minute on two cores). The app runs
as in production: an API key, two solver workers, a bounded queue, and a time limit cap
of one second so that a slow solve cannot pass for a hang.

Checked on every response: no 5xx, a documented status code, content type, headers and
body that conform to the schema, schema-violating input rejected, the key enforced,
unsupported methods refused, no reply slower than :data:`HANG_S` (a read timeout), and
- our own rules - every 4xx names the problem, every 422 names at least one field, and
the body's ``request_id`` is the ``X-Request-ID`` header.

Two schemathesis checks are adapted, with reasons:

- ``positive_data_acceptance`` is off: the OpenAPI schema cannot carry the cross-field
  rules (exactly one of ``points`` / ``slicer_markups``, at least 8 distinct points,
  ``method: known`` needs positions, ...), so a schema-valid request may rightly get a
  422 naming the field. That a *good* frame is accepted is tested on real frames.
- ``negative_data_rejection`` is off for ``/v1/estimate/batch`` only: by design a bad
  frame gets its own error entry in a 200 reply and the others are still solved. It is
  replaced by an exact oracle (:func:`batch_reports_bad_frames`): a 200 batch reply
  must come from a request whose shared part is valid, with one result per frame, in
  order, and every frame that fails validation reported as failed.

The app's lifespan (warm-up, pool) is run by a Starlette ``TestClient`` owned by the
module fixture; schemathesis talks to it through :class:`NoLifespan`, because its pytest
plugin ends an ASGI app's lifespan after each test item, which would close the pool.
"""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from pydantic import ValidationError
from schemathesis.config import SchemathesisConfig

from rodforce.app.main import create_app
from rodforce.app.schemas import BatchRequest
from rodforce.app.settings import Settings
from tests.helpers import EXAMPLES, wait_ready

pytestmark = pytest.mark.slow  # long: live servers, fuzzing, SCIP

KEY = "fuzzing-key"
HANG_S = 15.0
MAX_EXAMPLES = 120


def _app():
    return create_app(Settings(workers=2, queue_size=8, max_time_limit_ms=1000.0, api_key=KEY,
                               example_file=EXAMPLES / "frame_known.json"))


class NoLifespan:
    """ASGI wrapper that answers lifespan events itself and forwards everything else to
    ``app`` (set by the fixture once the real lifespan runs)."""

    def __init__(self) -> None:
        self.app = None
        self.client: TestClient | None = None  # the fixture's client (owns the lifespan)

    async def __call__(self, scope, receive, send):
        if scope["type"] == "lifespan":
            while True:
                message = await receive()
                if message["type"] == "lifespan.startup":
                    await send({"type": "lifespan.startup.complete"})
                else:
                    await send({"type": "lifespan.shutdown.complete"})
                    return
        assert self.app is not None, "the app fixture has not started the service"
        await self.app(scope, receive, send)


CONFIG = SchemathesisConfig.from_dict({
    "seed": 20261212,
    "generation": {"max-examples": MAX_EXAMPLES},
    "phases": {"stateful": {"enabled": False}},
    "auth": {"openapi": {"APIKeyHeader": {"api_key": KEY}}},
    "checks": {"positive_data_acceptance": {"enabled": False}},
    "operations": [{"include-path": "/v1/estimate/batch",
                    "checks": {"negative_data_rejection": {"enabled": False}}}],
})
TARGET = NoLifespan()
schema = schemathesis.openapi.from_dict(_app().openapi(), config=CONFIG)
schema.app = TARGET


@pytest.fixture(scope="module")
def service() -> Iterator[NoLifespan]:
    with TestClient(_app()) as client:
        wait_ready(client)
        TARGET.app, TARGET.client = client.app, client
        try:
            yield TARGET
        finally:
            TARGET.app = TARGET.client = None


def _json(response):
    try:
        return json.loads(response.content)
    except ValueError:
        return None


def errors_are_named(ctx, response, case) -> None:
    """Every 4xx/5xx says what is wrong; every 422 names a field; request ids match."""
    if response.status_code < 400:
        return
    body = _json(response)
    assert isinstance(body, dict) and body.get("message"), response.content[:300]
    if response.status_code in (401, 413, 422):
        assert body.get("errors"), f"{response.status_code} without a named field: {body}"
        assert all(e.get("field") for e in body["errors"]), body
    rid = response.headers.get("x-request-id")
    assert rid and body.get("request_id") == rid[0], (rid, body.get("request_id"))


def batch_reports_bad_frames(ctx, response, case) -> None:
    """A 200 batch reply: valid shared part, one result per frame in order, and every
    frame that fails validation reported as failed (see the module docstring)."""
    if case.operation.path != "/v1/estimate/batch" or response.status_code != 200:
        return
    sent = json.loads(response.request.body)
    try:
        req = BatchRequest.model_validate(sent)
    except ValidationError as exc:
        raise AssertionError(f"invalid batch accepted: {exc.errors()[:2]}") from None
    results = _json(response)["results"]
    assert [r["index"] for r in results] == list(range(len(req.frames)))
    for i, item in enumerate(results):
        try:
            req.frame_request(i)
        except (ValidationError, ValueError):
            assert not item["ok"] and item["error"]["errors"], (i, item)


@schema.parametrize()
@settings(deadline=None, database=None, suppress_health_check=list(HealthCheck))
def test_api_conforms_to_its_schema(case, service):
    case.call_and_validate(timeout=HANG_S,
                           additional_checks=[errors_are_named, batch_reports_bad_frames])


# -- what the fuzzing found, kept as fixed cases ------------------------------------------
@pytest.mark.parametrize(("body", "why"), [
    (b"*\xff/", "codec can't decode"),  # not UTF-8: FastAPI answered 400 with no field
    (b"[" * 100_000 + b"]" * 100_000, "recursion"),  # nesting deeper than json.loads goes
    (b'{"n_nodes": ' + b"7" * 5000 + b"}", "4300 digits"),  # int(str) digit limit
])
@pytest.mark.parametrize("path", ["/v1/estimate", "/v1/estimate/batch", "/v1/simulate"])
def test_undecodable_bodies_are_422_naming_the_body(service, path, body, why):
    r = service.client.post(path, content=body, headers={"Content-Type": "application/json",
                                                          "X-API-Key": KEY})
    assert r.status_code == 422, r.text[:300]
    assert r.json()["errors"][0]["field"] == "body" and why in r.json()["message"]
