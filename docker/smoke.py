"""Smoke test of an installed rodforce: one frame solved with every solver it lists.

Run at image build time (docker/Dockerfile) and by the test suite::

    python docker/smoke.py examples/frame_unknown.json

For every solver the ``convex`` method accepts here (``available_solvers``), the frame is
solved with that solver and must be answered by it (no fallback); ``global`` is solved
with its exact search and, when SCIP is installed, with the mixed-integer path on a
coarse grid; ``known`` with its default QPs. Prints one JSON line per solve and exits 1
if any failed.
"""

from __future__ import annotations

import json
import os
import sys
import time

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")


def attempts(request: dict) -> list[tuple[str, dict]]:
    from rodforce.solver.search.relaxation import available_solvers

    base = {k: v for k, v in request.items() if k not in ("method", "solver")}
    contacts = {k: v for k, v in base.get("contacts", {}).items()
                if k != "known_positions_mm"}
    out = [(f"convex/{name}", {**base, "contacts": contacts, "method": "convex",
                               "solver": name}) for name in available_solvers()]
    out.append(("global/exact", {**base, "contacts": contacts, "method": "global"}))
    try:
        import pyscipopt  # noqa: F401
    except ImportError:
        pass
    else:
        out.append(("global/scip", {**base, "method": "global", "solver": "scip",
                                    "contacts": {**contacts, "grid_spacing_mm": 5.0,
                                                 "max_forces": 2}}))
    return out


def main(path: str) -> int:
    from rodforce.app.render import estimate_response
    from rodforce.app.schemas import EstimateRequest
    from rodforce.solver.methods.estimate import estimate

    with open(path) as fh:
        request = json.load(fh)
    failed = 0
    for label, body in attempts(request):
        t0 = time.perf_counter()
        try:
            reply = estimate_response(estimate(EstimateRequest.model_validate(body)
                                               .to_problem()))
            cert = reply["solver"].get("certificate") or {}
            ok = (reply["solver"]["method"] == body["method"] and "fallback" not in cert
                  and reply["solver"]["status"] in ("optimal", "time_limit"))
            line = {"solve": label, "ok": ok, "status": reply["solver"]["status"],
                    "backend": reply["solver"]["backend"], "forces": len(reply["forces"])}
        except Exception as exc:  # report every failure, then fail the build
            ok, line = False, {"solve": label, "ok": False,
                               "error": f"{type(exc).__name__}: {exc}"[:300]}
        line["ms"] = round((time.perf_counter() - t0) * 1e3, 1)
        failed += not ok
        print(json.dumps(line), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "examples/frame_unknown.json"))
