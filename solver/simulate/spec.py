"""Input checking for :mod:`rodforce.solver.simulate.rod`: numbers, vectors, tables and the JSON
spec.

Every error is a :class:`rodforce.errors.InputError` whose ``field`` is the offending
field's path (``rod.bending_stiffness_Nmm2``, ``loads[1].s_mm``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from rodforce.errors import InputError

Table = tuple[tuple[float, ...], ...]

ROD_KEYS = {"length_mm", "bending_stiffness_Nmm2", "dim", "base_position_mm", "base_tangent",
            "rest_curvature_per_mm", "base_normal"}
LOAD_KEYS = {"s_mm", "kind", "force_mN", "normal_mN", "tangential_mN", "normal_direction"}


def finite(x: Any, name: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise InputError(f"{name}", f"must be a number, got {x!r}") from None
    if not np.isfinite(v):
        raise InputError(f"{name}", f"must be finite, got {x!r}")
    return v


def vector(x: Any, name: str, length: int | None = None) -> tuple[float, ...]:
    if isinstance(x, (str, bytes)) or not hasattr(x, "__len__"):
        raise InputError(f"{name}", f"must be a list of numbers, got {x!r}")
    v = tuple(finite(c, f"{name}[{i}]") for i, c in enumerate(x))
    if length is not None and len(v) != length:
        raise InputError(f"{name}", f"must have {length} components (the rod's dim), got {len(v)}")
    return v


def table(x: Any, name: str, width: int, positive: bool = False) -> Table:
    if isinstance(x, (str, bytes)) or not hasattr(x, "__len__") or len(x) == 0:
        raise InputError(f"{name}", "must be a non-empty list of rows [s_mm, value...]")
    rows = tuple(vector(r, f"{name}[{i}]", width) for i, r in enumerate(x))
    s = np.array([r[0] for r in rows])
    if np.any(np.diff(s) < 0):
        raise InputError(f"{name}", "must be sorted by s_mm (non-decreasing)")
    if positive and any(r[1] <= 0 for r in rows):
        raise InputError(f"{name}", "values must be positive")
    return rows


def prefixed(prefix: str, make: Callable[[], Any]) -> Any:
    """Call ``make`` and put ``prefix.`` in front of the field its InputError names."""
    try:
        return make()
    except InputError as exc:
        raise InputError(f"{prefix}.{exc.field}", exc.problem) from None
    except TypeError as exc:
        raise InputError(prefix, str(exc)) from None


def parse_spec(spec: Any) -> tuple[dict, list[dict], int, float]:
    """Split a JSON spec into Rod kwargs, PointLoad kwargs, n_nodes and tol.

    Unknown keys are errors: a typo must not silently fall back to a default.
    """
    if not isinstance(spec, dict):
        raise InputError("spec", "must be an object with 'rod' and 'loads'")
    unknown = set(spec) - {"rod", "loads", "n_nodes", "tol"}
    if unknown:
        raise InputError(f"{sorted(unknown)[0]}", "unknown field")
    rod = spec.get("rod", {})
    if not isinstance(rod, dict):
        raise InputError("rod", "must be an object")
    bad = set(rod) - ROD_KEYS
    if bad:
        raise InputError(f"rod.{sorted(bad)[0]}", "unknown field")
    rod_kw = dict(rod)
    if "dim" not in rod_kw:
        for key in ("base_position_mm", "base_tangent"):
            if isinstance(rod_kw.get(key), (list, tuple)) and len(rod_kw[key]) == 3:
                rod_kw["dim"] = 3
    raw = spec.get("loads", [])
    if not isinstance(raw, (list, tuple)):
        raise InputError("loads", "must be a list")
    loads_kw = []
    for i, ld in enumerate(raw):
        if not isinstance(ld, dict):
            raise InputError(f"loads[{i}]", "must be an object")
        bad = set(ld) - LOAD_KEYS
        if bad:
            raise InputError(f"loads[{i}].{sorted(bad)[0]}", "unknown field")
        if "s_mm" not in ld:
            raise InputError(f"loads[{i}].s_mm", "is required")
        loads_kw.append(dict(ld))
    n_nodes = spec.get("n_nodes", 532)
    if isinstance(n_nodes, bool) or not isinstance(n_nodes, (int, np.integer)) or n_nodes < 2:
        raise InputError("n_nodes", f"must be an integer >= 2, got {n_nodes!r}")
    return rod_kw, loads_kw, int(n_nodes), finite(spec.get("tol", 1e-10), "tol")
