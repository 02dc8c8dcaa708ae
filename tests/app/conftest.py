"""Fixtures for the service tests: apps with chosen settings, example frames."""

from __future__ import annotations

import copy
import json
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from tests.helpers import EXAMPLES, running_app


@pytest.fixture(scope="session")
def client() -> Iterator[TestClient]:
    """The default app (no API key, 2 workers), shared by the read-only tests. Threads:
    tests substitute ``estimate_fn`` and block workers with closures, and a thread app
    starts in a fraction of a process app's time (tests/app/test_worker_processes.py has
    those)."""
    with running_app(workers=2, worker_kind="threads") as c:
        yield c


@pytest.fixture(scope="session")
def _frames() -> dict:
    return {name: json.loads((EXAMPLES / f"{name}.json").read_text())
            for name in ("frame_known", "frame_unknown", "truth")}


@pytest.fixture
def known(_frames) -> dict:
    """The built-in example request (method known), a fresh copy per test."""
    return copy.deepcopy(_frames["frame_known"])


@pytest.fixture
def unknown(_frames) -> dict:
    return copy.deepcopy(_frames["frame_unknown"])


@pytest.fixture(scope="session")
def truth(_frames) -> dict:
    return _frames["truth"]


