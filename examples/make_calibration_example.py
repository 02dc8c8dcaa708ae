"""Write the calibration example: a simulated soft-tipped wire, five frames with known loads.

``python examples/make_calibration_example.py`` writes ``examples/calibrate_soft_tip.json``
(the body of ``POST /v1/calibrate``; ``rodforce calibrate examples/calibrate_soft_tip.json``)
and the viewer's copy ``app/viewer/static/calibrate-example.json``, and prints the true
profile. The wire is :func:`rodforce.solver.evaluation.calibration.make_wire` with seed 7
(the nonlinear simulator, 0.1 mm white noise per coordinate).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rodforce.solver.evaluation.calibration import make_wire, noisy

HERE = Path(__file__).resolve().parent
SEED = 7


def main() -> None:
    rng = np.random.default_rng(SEED)
    wire = make_wire(rng, "soft_tip", 5, n_held_back=0)
    frames = []
    for i, sim in enumerate(wire.frames):
        pts = noisy(sim, rng)
        frames.append({
            "id": f"bench-{i + 1}",
            "centerline": {"points": np.round(pts, 4).tolist(), "order": "tip_to_base"},
            "loads": [{"s_mm": round(float(s), 3), "force_mN": np.round(f, 3).tolist()}
                      for s, f in zip(sim.load_s_mm, sim.forces_mN, strict=True)],
        })
    body = {"frames": frames, "anchor": {"mode": "free"}, "profile": {"kind": "soft_tip"}}
    text = json.dumps(body, separators=(",", ":")) + "\n"
    (HERE / "calibrate_soft_tip.json").write_text(text)
    (HERE.parent / "app" / "viewer" / "static" / "calibrate-example.json").write_text(text)
    print(json.dumps({"true_profile": {"tip_length_mm": wire.tip_length_mm,
                                       "tip_Nmm2": wire.tip_Nmm2, "body_Nmm2": wire.body_Nmm2,
                                       "bending_stiffness_Nmm2": wire.ei_table}}))


if __name__ == "__main__":
    main()
