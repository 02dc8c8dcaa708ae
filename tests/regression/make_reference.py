"""Write the fixed regression set: requests and the replies the current code gives them.

Usage::

    python tests/regression/make_reference.py        # rewrites reference_replies.json.gz

52 frames from the independent nonlinear simulator (all five families, 0.05 and 0.1 mm
noise, free and known anchors, every sliding rule), each solved by every method. The
replies are the product's contract: ``test_reference_replies.py`` checks that the code
still gives them to 1e-9 relative. Regenerate only for a change that is meant to alter
answers, and say so in the commit and in CHANGELOG.md.
"""

from __future__ import annotations

import gzip
import json
import os
import sys
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
OUT = HERE / "reference_replies.json.gz"
METHODS = ("known", "paper", "convex", "global")
# (family, frames, seed)
PLAN = (("planar", 12, 7101), ("3d", 10, 7102), ("soft_tip", 10, 7103),
        ("three_forces", 10, 7104), ("preshaped", 10, 7105))
SLIDING = ("unknown", "inserting", "unknown", "retracting", "unknown", "none")


def requests() -> list[dict]:
    """The regression requests, without ``method`` (every method solves each)."""
    from rodforce.solver.evaluation.synthetic import make_cases

    out = []
    for family, count, seed in PLAN:
        rng = np.random.default_rng(seed)
        for i, case in enumerate(make_cases(seed, count, family=family)):
            sigma = 0.05 if i % 4 == 3 else 0.1
            pts = case.sim.points_mm + rng.normal(0.0, sigma, case.sim.points_mm.shape)
            req: dict = {
                "id": f"{family}-{i:02d}",
                "centerline": {"points": np.round(pts, 5).tolist(), "order": "tip_to_base",
                               "units": "mm"},
                "instrument": {"bending_stiffness_Nmm2": [list(map(float, r))
                                                          for r in case.ei_table]},
                "contacts": {"known_positions_mm": [round(float(s), 5)
                                                    for s in case.true_s_mm],
                             "max_forces": 3, "min_forces": 1},
                "friction": {"coefficient": float(case.mu),
                             "sliding": SLIDING[i % len(SLIDING)]},
            }
            if case.rest_points_mm is not None:
                req["instrument"]["rest_shape"] = {
                    "points": np.round(case.rest_points_mm, 6).tolist()}
            if i % 5 == 4:
                req["anchor"] = {"mode": "known", "at": "base",
                                 "position_mm": [float(v) for v in case.rod.base_position_mm],
                                 "tangent": [float(v) for v in case.rod.base_tangent]}
            # a sliding rule the truth breaks still has an answer: the rule is an input
            out.append(req)
    return out


def with_method(req: dict, method: str) -> dict:
    body = {k: v for k, v in req.items() if k != "id"}
    body["method"] = method
    if method != "known":
        body["contacts"] = {k: v for k, v in body["contacts"].items()
                            if k != "known_positions_mm"}
    return body


def reply(body: dict) -> dict:
    """The reply of the current code, as the CLI and the HTTP route give it."""
    from rodforce.app.render import estimate_response
    from rodforce.app.schemas import EstimateRequest
    from rodforce.solver.methods.estimate import estimate

    return estimate_response(estimate(EstimateRequest.model_validate(body).to_problem()))


def main() -> int:
    reqs = requests()
    replies = {}
    for req in reqs:
        for m in METHODS:
            replies[f"{req['id']}/{m}"] = reply(with_method(req, m))
        print(req["id"], file=sys.stderr)
    with gzip.open(OUT, "wt") as fh:
        json.dump({"requests": reqs, "replies": replies}, fh)
    print(f"{len(reqs)} frames x {len(METHODS)} methods -> {OUT}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
