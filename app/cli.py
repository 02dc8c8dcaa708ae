"""``rodforce`` command line: estimate, simulate, serve.

``estimate`` and ``simulate`` read the same JSON bodies as the HTTP routes and print
the same JSON responses; bad input exits with status 2 and a message naming the field.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from rodforce.errors import InputError

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    # Threaded BLAS makes the small dense kernels here several times slower.
    os.environ.setdefault(_var, "1")


def _read_json(path: str) -> dict:
    text = sys.stdin.read() if path == "-" else Path(path).read_text()
    return json.loads(text)


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


class _InputError(Exception):
    """Bad input: the message names the field; the CLI exits with status 2."""


def _solve(path: str):
    """Validate the request in ``path`` and estimate: (problem, result)."""
    from pydantic import ValidationError

    from rodforce.app.messages import field_errors, one_line
    from rodforce.app.schemas import EstimateRequest
    from rodforce.solver.methods.estimate import estimate

    try:
        problem = EstimateRequest.model_validate(_read_json(path)).to_problem()
        return problem, estimate(problem)
    except (OSError, json.JSONDecodeError) as exc:
        raise _InputError(f"{path}: {exc}") from exc
    except ValidationError as exc:
        raise _InputError(one_line(field_errors(exc.errors()))) from exc
    except InputError as exc:  # the same words as the HTTP 422
        raise _InputError(one_line([{"field": exc.field, "message": exc.problem}])) from exc


def cmd_estimate(args: argparse.Namespace) -> int:
    from rodforce.app.render import estimate_response

    _, result = _solve(args.file)
    print(json.dumps(estimate_response(result), indent=2 if args.pretty else None))
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from rodforce.solver.simulate.rod import simulate_from_dict

    try:
        sim = simulate_from_dict(_read_json(args.file))
    except (OSError, json.JSONDecodeError) as exc:
        return _fail(f"{args.file}: {exc}")
    except InputError as exc:
        return _fail(str(exc))
    print(json.dumps(sim.to_dict(), indent=2 if args.pretty else None))
    return 0 if sim.converged else 1


def _extra(module: str, extra: str):
    """Import ``module`` of an optional extra, or exit with the install line."""
    import importlib

    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise _InputError(f"this command needs the '{extra}' extra ({exc.name} is not "
                          f"installed): pip install 'rodforce[{extra}]'") from None


def cmd_plot(args: argparse.Namespace) -> int:
    plot_frame = _extra("rodforce.app.plot", "plot").plot_frame

    problem, result = _solve(args.file)
    plot_frame(problem, result, args.output)
    print(args.output)
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    serve = _extra("rodforce.app.server", "service").serve

    serve(host=args.host, port=args.port, workers=args.workers)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rodforce", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("estimate", help="estimate contact forces for one frame (JSON file or -)")
    p.add_argument("file")
    p.add_argument("--pretty", action="store_true")
    p.set_defaults(func=cmd_estimate)
    p = sub.add_parser("simulate", help="nonlinear forward simulation (JSON file or -)")
    p.add_argument("file")
    p.add_argument("--pretty", action="store_true")
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser("plot", help="draw a frame's estimate as a PNG")
    p.add_argument("file")
    p.add_argument("-o", "--output", default="frame.png")
    p.set_defaults(func=cmd_plot)
    p = sub.add_parser("serve", help="start the HTTP service")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--workers", type=int, default=None, help="solver worker threads")
    p.set_defaults(func=cmd_serve)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except _InputError as exc:
        return _fail(str(exc))


if __name__ == "__main__":
    sys.exit(main())
