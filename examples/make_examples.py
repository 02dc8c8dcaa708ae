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
- ``frame_slicer.json``: a 3D frame (two contacts in different planes) whose centerline
  is a 3D Slicer markups curve (``.mrk.json`` document, 200 control points, LPS mm: the
  wire runs up from an inferior access, tip superior), positions to be found.
- ``sequence.json``: a sequence request (``POST /v1/estimate/sequence``) of 12 frames at
  15 frames/s in which a second contact appears at frame 3 and grows, 200 points a frame.

The built-in examples of the service (``GET /v1/examples``) are packaged copies of
``frame_known``, ``frame_unknown``, ``frame_slicer`` and ``sequence`` in
``app/viewer/examples/`` (so they ship in the wheel); this script writes both.

Coordinates are rounded to 0.1 µm (1 µm in the two larger files) so the files do not
depend on the last bits of the floating-point arithmetic.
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
PACKAGED = HERE.parent / "app" / "viewer" / "examples"
"""Where the service's built-in examples are installed from (package data)."""
PACKAGED_NAMES = ("frame_known.json", "frame_unknown.json", "frame_slicer.json",
                  "sequence.json")

SEED = 11  # planar case with two forces on opposite sides of the wire
NOISE_SEED = 1011
NOISE_MM = 0.1
SLICER_SEED, SLICER_NOISE_SEED = 23, 1023  # 3D case, contacts 28 mN at the tip, 52 mN
SEQUENCE_SEED, SEQUENCE_NOISE_SEED = 7, 1007  # "appearing": a second contact at frame 3
POINTS_PER_FRAME = 200
# Simulator frame (base at the origin, tip towards -x) to LPS mm: the simulator's -x is
# superior (S), y is left (L), z posterior (P); the base sits at the offset below.
LPS_OFFSET_MM = (15.0, 120.0, -260.0)
SLICER_SCHEMA = ("https://raw.githubusercontent.com/slicer/slicer/main/Modules/Loadable/"
                 "Markups/Resources/Schema/markups-schema-v1.0.3.json#")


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


def _decimate(points: np.ndarray, n: int = POINTS_PER_FRAME) -> np.ndarray:
    """``n`` of the points, evenly spaced by index (both ends kept; the noise stays white)."""
    idx = np.unique(np.round(np.linspace(0, len(points) - 1, n)).astype(int))
    return np.asarray(points)[idx]


def _to_lps(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    return np.stack([p[:, 1], p[:, 2], -p[:, 0]], axis=1) + np.asarray(LPS_OFFSET_MM)


def _slicer_document(points_lps: np.ndarray) -> dict:
    """A 3D Slicer markups document (as saved in a ``.mrk.json`` file) with one curve."""
    return {
        "@schema": SLICER_SCHEMA,
        "markups": [{
            "type": "Curve", "coordinateSystem": "LPS", "coordinateUnits": "mm",
            "name": "guidewire",
            "controlPoints": [
                {"id": str(i + 1), "label": f"guidewire-{i + 1}",
                 "position": _round(p, 3), "positionStatus": "defined"}
                for i, p in enumerate(points_lps)
            ],
        }],
    }


def build_viewer() -> dict[str, str]:
    """File name -> file text of the 3D Slicer frame and the sequence (built-in examples
    of the viewer besides ``frame_known`` and ``frame_unknown``)."""
    from rodforce.solver.evaluation.sequences import make_sequences
    from rodforce.solver.evaluation.synthetic import make_cases

    case = make_cases(SLICER_SEED, 1, family="3d", n_forces=2)[0]
    points = _decimate(case.noisy_points(NOISE_MM, np.random.default_rng(SLICER_NOISE_SEED)))
    slicer = {
        "centerline": {"slicer_markups": _slicer_document(_to_lps(points)),
                       "order": "tip_to_base"},
        "instrument": {"bending_stiffness_Nmm2": [_round(r, 3) for r in case.ei_table]},
        "anchor": {"mode": "free"},
        "contacts": {"max_forces": 2, "min_forces": 1, "min_spacing_mm": 10.0,
                     "search_range_mm": [0.0, 140.0], "grid_spacing_mm": 1.0},
        "friction": {"coefficient": 0.3,
                     "sliding": "inserting" if case.sliding_sign > 0 else "retracting"},
        "method": "auto",
    }
    seq = make_sequences(SEQUENCE_SEED, 1, "appearing", n_frames=12)[0]
    frames = [np.round(_decimate(p), 3)
              for p in seq.noisy_frames(np.random.default_rng(SEQUENCE_NOISE_SEED))]
    sequence = seq.to_request(frames, tracking={"window_frames": 8})
    for f in sequence["frames"]:
        f["t_s"] = round(f["t_s"], 6)
        f["centerline"]["points"] = _round(f["centerline"]["points"], 3)
    return {"frame_slicer.json": _dump(slicer), "sequence.json": _dump(sequence)}


def packaged(files: dict[str, str]) -> dict[Path, str]:
    """Path -> text of every file this script writes: the examples and their packaged
    copies."""
    out = {HERE / name: text for name, text in files.items()}
    out.update({PACKAGED / name: files[name] for name in PACKAGED_NAMES})
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare instead of writing")
    args = parser.parse_args(argv)
    stale = []
    for path, text in packaged({**build(), **build_viewer()}).items():
        name = str(path.relative_to(HERE.parent))
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(name)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            print(f"wrote {name}")
    if stale:
        print(f"out of date: {', '.join(stale)} (run python examples/make_examples.py)")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
