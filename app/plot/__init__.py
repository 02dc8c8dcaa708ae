"""``rodforce plot``: draw one frame's estimate, or a sequence's tracks, as a PNG
(matplotlib Agg, no display).

One module per figure:

- :mod:`~rodforce.app.plot.frame`: one frame's estimate (:func:`plot_frame`,
  :func:`frame_figure`): the view of the wire with the forces, the fit residual along s,
  the table of the forces and every warning of the reply;
- :mod:`~rodforce.app.plot.sequence`: a sequence's tracks over time (:func:`plot_sequence`,
  :func:`sequence_figure`), the reply of ``/v1/estimate/sequence`` or ``rodforce track``.

and the parts of a frame's figure: :mod:`~rodforce.app.plot.common` (colours, the names of
the axes and views, the words of a force), :mod:`~rodforce.app.plot.view` (the wire, its
arrows and intervals), :mod:`~rodforce.app.plot.panels` (the residual and the table),
:mod:`~rodforce.app.plot.layout` (labels placed so that no two texts overlap).
"""

from __future__ import annotations

import matplotlib

# Before any submodule imports pyplot: the CLI and the tests draw to files, with no display.
matplotlib.use("Agg")

from rodforce.app.plot.common import (  # noqa: E402
    ARROW_FRACTION,
    AXIS_NAMES,
    FORCE_COLOR,
    MIN_ARROW_FRACTION,
    TRUTH_COLOR,
    VIEW_NAMES,
    frame_of_request,
)
from rodforce.app.plot.frame import (  # noqa: E402
    FOOTER_WIDTH_CHARS,
    STATUS_WORDS,
    frame_figure,
    frame_footer,
    frame_title,
    plot_frame,
)
from rodforce.app.plot.sequence import (  # noqa: E402
    OKABE_ITO,
    UNTRACKED_COLOR,
    plot_sequence,
    sequence_figure,
    track_color,
    track_series,
)

__all__ = [
    "ARROW_FRACTION",
    "AXIS_NAMES",
    "FOOTER_WIDTH_CHARS",
    "FORCE_COLOR",
    "MIN_ARROW_FRACTION",
    "OKABE_ITO",
    "STATUS_WORDS",
    "TRUTH_COLOR",
    "UNTRACKED_COLOR",
    "VIEW_NAMES",
    "frame_figure",
    "frame_footer",
    "frame_of_request",
    "frame_title",
    "plot_frame",
    "plot_sequence",
    "sequence_figure",
    "track_color",
    "track_series",
]
