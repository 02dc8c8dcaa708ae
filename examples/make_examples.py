"""Regenerate the example requests from the nonlinear simulator (deterministic).

    python examples/make_examples.py          # write the files
    python examples/make_examples.py --check  # exit 1 if a committed file differs

Writes, next to this script:

- ``frame_known.json``: one planar frame (200 mm guidewire, EI 600 N·mm², two
  contacts, 0.1 mm noise per coordinate) with the contact positions given (method
  ``known``). This is the service's built-in example (``GET /v1/example``).
- ``frame_unknown.json``: the same frame, contact positions to be found (method
  ``auto``: the best search method the server has).
- ``truth.json``: the simulator's true contact forces for that frame.

Coordinates are rounded to 0.1 µm so the files do not depend on the last bits of the
floating-point arithmetic.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

SEED = 11  # planar case with two forces on opposite sides of the wire
NOISE_SEED = 1011
NOISE_MM = 0.1


def _round(values, ndigits: int):
    return np.round(np.asarray(values, dtype=float), ndigits).tolist()


def _dump(obj) -> str:
    """Indented JSON with each innermost list of numbers on one line."""
    text = json.dumps(obj, indent=2, ensure_ascii=False)
    return re.sub(
        r"\[\s+([-+\d.eE,\s]+?)\s+\]",
        lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]",
        text,
    ) + "\n"


def build() -> dict[str, str]:
    """File name -> file text, for every example file."""
    from rodforce.solver.evaluation.synthetic import make_cases

    case = make_cases(SEED, 1, family="planar", n_forces=2)[0]
    points = case.noisy_points(NOISE_MM, np.random.default_rng(NOISE_SEED))
    sliding = "inserting" if case.sliding_sign > 0 else "retracting"
    common = {
        "centerline": {"points": _round(points, 4), "order": "tip_to_base", "units": "mm"},
        "instrument": {"bending_stiffness_Nmm2": [_round(r, 3) for r in case.ei_table]},
        "anchor": {"mode": "free"},
    }
    friction = {"coefficient": 0.3, "sliding": sliding}
    known = {
        **common,
        "contacts": {"known_positions_mm": _round(case.true_s_mm, 2)},
        "friction": friction,
        "method": "known",
    }
    unknown = {
        **common,
        "contacts": {"max_forces": 2, "min_forces": 1, "min_spacing_mm": 10.0,
                     "search_range_mm": [0.0, 140.0], "grid_spacing_mm": 1.0},
        "friction": friction,
        "method": "auto",
    }
    truth = {
        "about": "True contact forces of the example frame (nonlinear simulator, "
                 f"rodforce.solver.evaluation.synthetic seed {SEED}, noise {NOISE_MM} mm "
                 f"seed {NOISE_SEED})",
        "mu": round(case.mu, 4),
        "forces": [
            {"s_mm": round(float(s), 3), "force_mN": _round(f, 3),
             "normal_mN": round(float(fn), 3), "tangential_mN": round(float(ft), 3)}
            for s, f, fn, ft in zip(case.true_s_mm, case.true_forces_mN, case.true_normal_mN,
                                    case.true_tangential_mN, strict=True)
        ],
    }
    return {"frame_known.json": _dump(known), "frame_unknown.json": _dump(unknown),
            "truth.json": _dump(truth)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare instead of writing")
    args = parser.parse_args(argv)
    stale = []
    for name, text in build().items():
        path = HERE / name
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(name)
        else:
            path.write_text(text)
            print(f"wrote {path}")
    if stale:
        print(f"out of date: {', '.join(stale)} (run python examples/make_examples.py)")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
