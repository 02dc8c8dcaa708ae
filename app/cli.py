"""``rodforce`` command line: estimate, track, simulate, calibrate, plot, reanalyze, serve.

``estimate``, ``track`` and ``simulate`` read the same JSON bodies as the HTTP routes
(``/v1/estimate``, ``/v1/estimate/sequence``, ``/v1/simulate``) and print the same JSON
responses; bad input exits with status 2 and a message naming the field.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from rodforce.errors import InputError
from rodforce.solver.problem import METHOD_NAMES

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


def _load(path: str):
    """The JSON in ``path`` (or stdin for ``-``); bad JSON is an input error."""
    try:
        return _read_json(path)
    except (OSError, json.JSONDecodeError) as exc:
        raise _InputError(f"{path}: {exc}") from exc


def _solve(path: str, data=None):
    """Validate the request in ``path`` (or ``data`` read from it) and estimate:
    (problem, result)."""
    from pydantic import ValidationError

    from rodforce.app.messages import field_errors, one_line
    from rodforce.app.schemas import EstimateRequest
    from rodforce.solver.methods.estimate import estimate

    try:
        data = _read_json(path) if data is None else data
        problem = EstimateRequest.model_validate(data).to_problem()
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


def _service():
    """The service object the routes use (settings from ``RODFORCE_*``, as for
    ``rodforce serve``), without its HTTP side: no pool thread is started."""
    import logging

    _extra("rodforce.app.service", "service")
    from rodforce.app.service import Service
    from rodforce.app.settings import Settings

    log = logging.getLogger("rodforce.cli")
    if not log.handlers:  # the service's own warnings (a frame that failed) on stderr
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
        log.addHandler(handler)
        log.propagate = False
    try:
        settings = Settings.from_env(workers=1)
    except ValueError as exc:
        raise _InputError(str(exc)) from None
    log.setLevel(logging.DEBUG if settings.log_level == "debug" else logging.WARNING)
    return Service(settings, log)


def _track(path: str, data=None) -> dict:
    """Validate the sequence request in ``path`` (or ``data`` read from it) and solve it
    with the code of ``POST /v1/estimate/sequence``: the reply."""
    _extra("rodforce.app.sequences", "service")
    from pydantic import ValidationError

    from rodforce.app.messages import field_errors, one_line
    from rodforce.app.sequence_schemas import SequenceRequest
    from rodforce.app.sequences import run_sequence

    data = _load(path) if data is None else data
    try:
        body = SequenceRequest.model_validate(data)
    except ValidationError as exc:
        raise _InputError(one_line(field_errors(exc.errors()))) from exc
    svc = _service()
    try:
        return run_sequence(svc, body)
    except InputError as exc:  # the same words as the HTTP 422
        raise _InputError(one_line([{"field": exc.field, "message": exc.problem}])) from exc


def cmd_track(args: argparse.Namespace) -> int:
    reply = _track(args.file)
    print(json.dumps(reply, indent=2 if args.pretty else None))
    return 0 if reply["failed"] == 0 else 1


def cmd_calibrate(args: argparse.Namespace) -> int:
    """``rodforce calibrate FILE.json``: the body of ``POST /v1/calibrate``, its reply."""
    from pydantic import ValidationError

    from rodforce.app.calibration_schemas import CalibrateRequest, CalibrationRefused, solve
    from rodforce.app.messages import field_errors, one_line

    data = _load(args.file)
    try:
        reply = solve(CalibrateRequest.model_validate(data))
    except ValidationError as exc:
        raise _InputError(one_line(field_errors(exc.errors()))) from exc
    except CalibrationRefused as exc:  # the same words as the HTTP 422
        raise _InputError(one_line(exc.errors)) from exc
    print(json.dumps(reply, indent=2 if args.pretty else None))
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


def is_sequence(data) -> bool:
    """Whether ``data`` is a sequence request or reply (it has ``frames``) rather than
    one frame's request."""
    return isinstance(data, dict) and "frames" in data


def cmd_plot(args: argparse.Namespace) -> int:
    plot = _extra("rodforce.app.plot", "plot")

    data = _load(args.file)
    if is_sequence(data):
        # a reply (it has its tracks) is drawn as it is; a request is solved first
        reply = data if "tracks" in data else _track(args.file, data)
        plot.plot_sequence(reply, args.output)
    else:
        problem, result = _solve(args.file, data)
        plot.plot_frame(problem, result, args.output, frame=plot.frame_of_request(data))
    print(args.output)
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    serve = _extra("rodforce.app.server", "service").serve

    if args.worker_kind is not None:
        # Through the environment, where the service reads its settings (and which the
        # worker processes inherit), so that --worker-kind and RODFORCE_WORKER_KIND are
        # one setting.
        os.environ["RODFORCE_WORKER_KIND"] = args.worker_kind
    serve(host=args.host, port=args.port, workers=args.workers)
    return 0


def cmd_compile(args: argparse.Namespace) -> int:
    import time

    from rodforce.solver import jit, search

    t0 = time.perf_counter()
    search.warm_up()
    took_s = time.perf_counter() - t0
    if not jit.CACHED:
        print("compile: numba finds no writable cache folder here (set NUMBA_CACHE_DIR); "
              "the search takes its numpy paths (the same answers, slower)", file=sys.stderr)
        return 1
    print(f"compile: the search kernels are in numba's cache ({took_s:.1f} s)", file=sys.stderr)
    return 0


def cmd_reanalyze(args: argparse.Namespace) -> int:
    _extra("rodforce.app.sequences", "service")
    _extra("distributed", "reanalyze")
    _extra("pyarrow", "reanalyze")
    from rodforce.app import reanalyze as ra

    try:
        summary = ra.reanalyze(args.inputs, args.out, scheduler=args.scheduler,
                               workers=args.workers, method=args.method,
                               chunk_frames=args.chunk_frames,
                               chunk_context=args.chunk_context, redo=args.redo,
                               progress=not args.quiet)
    except ra.ReanalyzeError as exc:
        raise _InputError(str(exc)) from None
    except KeyboardInterrupt:
        print("reanalyze: interrupted; the finished recordings are kept: run the same "
              "command again to resume", file=sys.stderr)
        return 130
    if not args.quiet:
        s = summary
        print(f"reanalyze: {s.done} done, {s.skipped} skipped, {s.failed} failed; "
              f"{s.frames_failed} of {s.frames} frames failed -> {s.out}", file=sys.stderr)
    return summary.exit_code


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rodforce", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("estimate", help="estimate contact forces for one frame (JSON file or -)")
    p.add_argument("file")
    p.add_argument("--pretty", action="store_true")
    p.set_defaults(func=cmd_estimate)
    p = sub.add_parser(
        "track", help="contact forces of a sequence of frames, tracked (JSON file or -)",
        description="Solve a sequence request (the body of POST /v1/estimate/sequence) and "
        "print its reply. Exit status: 0 every frame solved, 1 some frames have an error "
        "entry (the reply is printed), 2 the request itself is invalid.")
    p.add_argument("file")
    p.add_argument("--pretty", action="store_true")
    p.set_defaults(func=cmd_track)
    p = sub.add_parser("simulate", help="nonlinear forward simulation (JSON file or -)")
    p.add_argument("file")
    p.add_argument("--pretty", action="store_true")
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser(
        "calibrate", help="a wire's bending stiffness from frames with known loads (JSON "
        "file or -)", description="Solve a calibration request (the body of POST "
        "/v1/calibrate: frames with known loads) and print its reply: EI(s) with 95 % "
        "intervals, each frame's fit, warnings. Exit status 2 for bad input.")
    p.add_argument("file")
    p.add_argument("--pretty", action="store_true")
    p.set_defaults(func=cmd_calibrate)
    p = sub.add_parser("plot", help="draw a frame's estimate, or a sequence's tracks, as a PNG",
                       description="A frame request is estimated and drawn; a sequence "
                       "request (with frames) is tracked and its forces drawn over time; a "
                       "sequence reply is drawn as it is.")
    p.add_argument("file")
    p.add_argument("-o", "--output", default="frame.png")
    p.set_defaults(func=cmd_plot)
    p = sub.add_parser(
        "reanalyze", help="solve recorded runs on a Dask cluster, results as Parquet",
        description="Solve recordings (sequence requests, JSON Lines with a settings line "
        "first, single frames, or folders of them) on a Dask cluster and write forces/, "
        "frames/, errors/ (Parquet) and summary.json under --out; a rerun with the same "
        "--out skips finished recordings. Exit status: 0 all solved, 1 some recording or "
        "frame failed (see errors/), 2 the run could not start, 130 interrupted.")
    p.add_argument("inputs", nargs="+", metavar="INPUT")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--scheduler", default=None, help="tcp://host:8786 of a running "
                   "`dask scheduler` (default: a local cluster)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes "
                   "(default: one per core); with --scheduler, workers to wait for")
    p.add_argument("--method", default=None,
                   choices=list(METHOD_NAMES),
                   help="override every input's method")
    p.add_argument("--chunk-frames", type=int, default=2000, help="split pooled recordings "
                   "longer than this into chunks solved in parallel (0: never)")
    p.add_argument("--chunk-context", type=int, default=32,
                   help="frames solved before each chunk and discarded")
    p.add_argument("--redo", action="store_true", help="solve finished recordings again")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_reanalyze)
    p = sub.add_parser(
        "compile", help="compile the exact search's kernels into numba's cache",
        description="Compile (or load) the exact search's numba kernels once, so that no "
        "process pays for it at start: about a minute the first time on a machine, a few "
        "seconds after. `make run`, `make test` and the Docker build call it. Exit status "
        "1 where numba has no writable cache folder (NUMBA_CACHE_DIR).")
    p.set_defaults(func=cmd_compile)
    p = sub.add_parser("serve", help="start the HTTP service")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--workers", type=int, default=None, help="solver workers, each a "
                   "process (default: RODFORCE_WORKERS, else one per core)")
    p.add_argument("--worker-kind", choices=("processes", "threads"), default=None,
                   help="processes (default; RODFORCE_WORKER_KIND): estimates, batches and "
                   "sequences solve in the worker processes, one core each; threads: all "
                   "solves on threads of the one process (share about one core)")
    p.set_defaults(func=cmd_serve)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except _InputError as exc:
        return _fail(str(exc))


if __name__ == "__main__":
    sys.exit(main())
