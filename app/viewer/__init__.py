"""The browser side of the service: the viewer, the landing page, the offline API docs'
assets and the built-in examples, all shipped as package data (no CDN, no build step).

- ``home.html`` (``/``) and ``viewer.html`` (``/viewer``): static pages;
- ``static/``: the viewer's own script and style sheet, and ``static/vendor/`` with the
  libraries it and ``/docs`` / ``/redoc`` use (Plotly, Swagger UI, ReDoc, fonts; versions
  and checksums in ``static/vendor/VERSIONS.txt``, refreshed by ``vendor.py``);
- ``examples/``: the built-in example requests (packaged copies of the repository's
  ``examples/``, written by ``examples/make_examples.py``).

The routes are in :mod:`rodforce.app.pages`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
STATIC_DIR = HERE / "static"
EXAMPLES_DIR = HERE / "examples"
HOME_PAGE = HERE / "home.html"
VIEWER_PAGE = HERE / "viewer.html"


@dataclass(frozen=True)
class Example:
    """One built-in example request."""

    name: str
    kind: str  # "frame" (POST /v1/estimate) or "sequence" (POST /v1/estimate/sequence)
    title: str
    description: str

    @property
    def path(self) -> Path:
        return EXAMPLES_DIR / f"{self.name}.json"

    @property
    def endpoint(self) -> str:
        return "/v1/estimate/sequence" if self.kind == "sequence" else "/v1/estimate"

    def load(self) -> dict:
        """The request body (a fresh dict on every call)."""
        return json.loads(self.path.read_text())


EXAMPLES: tuple[Example, ...] = (
    Example("frame_known", "frame", "Planar frame, known contact positions",
            "200 mm guidewire (EI 600 N·mm²) with two contacts whose positions are given "
            "(method known); 0.1 mm noise."),
    Example("frame_unknown", "frame", "Planar frame, contact positions to be found",
            "The same frame; where the wire touches is searched for (method auto)."),
    Example("frame_slicer", "frame", "3D Slicer curve (LPS)",
            "A 3D frame given as a 3D Slicer markups curve (.mrk.json, LPS mm) with two "
            "contacts in different planes, positions to be found."),
    Example("sequence", "sequence", "Sequence: a contact appears",
            "12 frames at 15 frames/s: one steady contact, a second one appearing at "
            "frame 3 and growing; tracked across frames."),
)
"""The built-in examples, in the order ``GET /v1/examples`` lists them (the first one is
also ``GET /v1/example``'s default)."""


def example(name: str) -> Example | None:
    """The built-in example called ``name``, or None."""
    return next((e for e in EXAMPLES if e.name == name), None)
