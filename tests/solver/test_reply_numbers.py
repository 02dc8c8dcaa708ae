"""How a reply rounds its numbers (rodforce.solver.problem): the array path gives the very
floats the one-number path gives."""

from __future__ import annotations

import math

import numpy as np

from rodforce.solver.problem import _number, _numbers


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a)
                                                == math.copysign(1, b))


def test_the_array_rounding_is_the_one_number_rounding_bit_for_bit():
    rng = np.random.default_rng(20261224)
    a = rng.normal(size=50_000) * 10.0 ** rng.uniform(-14, 9, size=50_000)
    # Just below powers of ten (where the leading digit's position is decided) and
    # values that are halfway at the last kept digit.
    k = rng.integers(-9, 9, size=2000)
    near = 10.0 ** k * (1 - rng.uniform(0, 1e-9, size=2000))
    halfway = np.round(rng.uniform(1, 10, size=2000), 9) + 5e-10
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -1.7976931348623157e308])
    values = np.concatenate([a, near, -near, halfway, special])
    # All finite (one format and one parse), and with the non-finite (one by one).
    for some in (values[np.isfinite(values)], values):
        got = _numbers(some)
        bad = [(v, g, _number(v)) for v, g in zip(some.tolist(), got, strict=True)
               if not _same(g, _number(v))]
        assert not bad, bad[:5]
        assert all(type(g) is float for g in got)


def test_an_array_of_any_shape_is_flattened_in_order():
    pts = np.array([[1.23456789012345, -2.0], [3e-7, 4.5e6]])
    assert _numbers(pts) == [_number(v) for v in pts.ravel()]
