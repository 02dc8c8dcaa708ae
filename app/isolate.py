"""Run the nonlinear simulator in a child process that is killed at its time limit.

A thread cannot be stopped, and a long rod with many loads or table rows keeps the
simulator busy for seconds to minutes (or fills memory). Each ``/v1/simulate``
request therefore runs ``python -m rodforce.app.isolate`` with the spec on stdin and the
result on stdout: at the time limit the child is killed and its worker is free
again. Starting the child costs about 0.25 s (imports), acceptable for a researcher's
endpoint and not paid by ``/v1/estimate``. Nothing is written to disk.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from rodforce.errors import InputError


class ChildTimeout(Exception):
    """The child did not finish in time and was killed."""


class ChildCrashed(Exception):
    """The child died without an answer (e.g. killed for memory)."""


class ChildUnavailable(Exception):
    """The child could not be started at all (no interpreter, no permission, no
    process left): the server's fault, not the request's."""


# The child imports rodforce as this process did: the site directories of this process
# are added (with their .pth files, where an editable install keeps its import hook) even
# when the interpreter alone would not find them (a system Python given a venv's
# site-packages).
_BOOT = ("import json, site, sys; [site.addsitedir(d) for d in json.loads(sys.argv.pop(1))]; "
         "from rodforce.app.isolate import _main; sys.exit(_main())")


def _site_dirs() -> list[str]:
    return [p for p in sys.path if p.rstrip("/").endswith(("site-packages", "dist-packages"))]


def simulate_isolated(spec: dict, timeout_s: float) -> dict:
    """``rodforce.solver.simulate.rod.simulate_from_dict(spec).to_dict()`` in a child process.

    Raises
    ------
    rodforce.errors.InputError
        The simulator's own error for bad input (field and problem).
    ChildTimeout
        Not finished within ``timeout_s`` (the child is killed).
    ChildCrashed
        The child died or answered with something else than a result.
    ChildUnavailable
        The child could not be started.
    """
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "OMP_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _BOOT, json.dumps(_site_dirs())],
            input=json.dumps(spec).encode(),
            capture_output=True, timeout=timeout_s, env=env, check=False,
        )
    except subprocess.TimeoutExpired:  # subprocess.run has killed the child
        raise ChildTimeout(f"no result within {timeout_s * 1e3:.0f} ms") from None
    except OSError as exc:  # found running as an unprivileged user: an unreachable python
        raise ChildUnavailable(f"{type(exc).__name__}: {exc.strerror or exc}") from None
    try:
        kind, payload = json.loads(proc.stdout)
    except (ValueError, TypeError):
        tail = proc.stderr.decode(errors="replace").strip().splitlines()[-1:] or [""]
        raise ChildCrashed(
            f"the simulator process ended without a result (exit {proc.returncode}) {tail[0]}"
        ) from None
    if kind == "ok":
        return payload
    if kind == "input_error":
        raise InputError(*payload)
    raise ChildCrashed(payload)


def _main() -> int:
    try:
        spec = json.loads(sys.stdin.buffer.read())
        from rodforce.solver.simulate.rod import simulate_from_dict

        out = ["ok", simulate_from_dict(spec).to_dict()]
    except InputError as exc:
        out = ["input_error", [exc.field, exc.problem]]
    except Exception as exc:  # report it; the parent turns it into a 422
        out = ["error", f"{type(exc).__name__}: {exc}"]
    sys.stdout.write(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(_main())
