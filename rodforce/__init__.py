"""rodforce: contact forces on a guidewire, catheter or continuum robot from its shape.

The library API (the HTTP service and the ``rodforce`` command line use the same
solver)::

    import rodforce
    result = rodforce.estimate(points_mm, 600.0, known_positions_mm=[47.6, 90.2],
                               friction={"coefficient": 0.3, "sliding": "inserting"})
    for f in result.forces:
        print(f.s_mm, f.magnitude_mN, f.ci95_range_mN)

    recording = rodforce.track(frames, 600.0, tracking={"window_frames": 8})
    tracker = rodforce.Tracker(600.0); result = tracker.push(points_mm)   # live

Units: mm, mN, N·mm²; arclength ``s`` from the distal tip. Names are loaded on first
use, so ``import rodforce`` is cheap.
"""

from __future__ import annotations

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

try:
    __version__ = version("rodforce")
except PackageNotFoundError:  # run from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["Calibration", "Force", "InputError", "LimitExceeded", "PointLoad", "Problem",
           "Recording", "Result", "Rod", "Simulation", "Tracker", "__version__", "calibrate",
           "estimate", "estimate_error_model", "make_problem", "reanalyze", "simulate",
           "track"]

_WHERE = {
    "estimate": "rodforce.api", "make_problem": "rodforce.api",
    "estimate_error_model": "rodforce.api",
    "Problem": "rodforce.solver.problem", "Result": "rodforce.solver.problem",
    "Force": "rodforce.solver.problem",
    "InputError": "rodforce.errors", "LimitExceeded": "rodforce.errors",
    "simulate": "rodforce.solver.simulate", "Rod": "rodforce.solver.simulate",
    "PointLoad": "rodforce.solver.simulate", "Simulation": "rodforce.solver.simulate",
    "reanalyze": "rodforce.app.reanalyze",
    "track": "rodforce.tracking", "Tracker": "rodforce.tracking",
    "Recording": "rodforce.tracking",
    "calibrate": "rodforce.calibration", "Calibration": "rodforce.solver.calibrate",
}

if TYPE_CHECKING:
    from rodforce.api import estimate, estimate_error_model, make_problem
    from rodforce.app.reanalyze import reanalyze
    from rodforce.calibration import calibrate
    from rodforce.errors import InputError, LimitExceeded
    from rodforce.solver.calibrate import Calibration
    from rodforce.solver.problem import Force, Problem, Result
    from rodforce.solver.simulate import PointLoad, Rod, Simulation, simulate
    from rodforce.tracking import Recording, Tracker, track


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(import_module(_WHERE[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'rodforce' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
