"""Helpers shared by the tests (fixtures are in the ``conftest.py`` files).

Paths of the repository, a ready app for the service tests, the Docker image's
instructions read from ``docker/Dockerfile``, a free port and a real server process on
it, loading a benchmark script, the pooled accuracy of a method on simulated frames, and
the inputs several test modules build on: a J-tipped wire's frame and a sequence reply
(tests import them from here, never from another test module).
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import shlex
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"
DOCKERFILE = REPO / "docker" / "Dockerfile"


# -- the service --------------------------------------------------------------------------
def wait_ready(client, timeout_s: float = 60.0) -> None:
    """Poll ``/readyz`` of a TestClient until 200 (fails on ``failed`` or timeout)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        r = client.get("/readyz")
        if r.status_code == 200:
            return
        assert r.json()["status"] != "failed", r.json()
        time.sleep(0.02)
    raise AssertionError("service did not become ready")


@contextlib.contextmanager
def running_app(**settings) -> Iterator:
    """A TestClient on a fresh app with ``Settings(**settings)``, once it is ready."""
    from fastapi.testclient import TestClient

    from rodforce.app.main import create_app
    from rodforce.app.settings import Settings

    settings.setdefault("example_file", EXAMPLES / "frame_known.json")
    app = create_app(Settings(**settings))
    with TestClient(app) as client:
        wait_ready(client)
        yield client


def fields_of(reply: dict) -> list[str]:
    """The ``field`` of every entry of an error reply."""
    return [e["field"] for e in reply.get("errors", [])]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ready(port: int) -> bool:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/readyz", timeout=1) as r:
            return r.status == 200
    except OSError:  # not listening yet, or 503 while warming up
        return False


@contextlib.contextmanager
def live_server(argv_at: Callable[[int], list[str]], env: dict, cwd: Path, logs: Path,
                attempts: int = 3, timeout_s: float = 90.0) -> Iterator[SimpleNamespace]:
    """A real server process, ``argv_at(port)`` on a free port of 127.0.0.1, once its
    ``/readyz`` answers 200; stdout and stderr to ``logs/stdout``, ``logs/stderr``.

    Another process may take the free port before the server binds it: a server that
    exits while starting is started again on a new port, up to ``attempts`` times.
    Yields ``SimpleNamespace(proc, port, base, argv)``; the process is killed on exit.
    """
    for _attempt in range(attempts):
        port = free_port()
        argv = argv_at(port)
        with open(logs / "stdout", "wb") as out, open(logs / "stderr", "wb") as err:
            proc = subprocess.Popen(argv, cwd=cwd, env=env, stdout=out, stderr=err)
        t0 = time.monotonic()
        while proc.poll() is None and time.monotonic() - t0 < timeout_s and not _ready(port):
            time.sleep(0.1)
        if proc.poll() is None:
            break
    assert proc.poll() is None, (logs / "stderr").read_text()[-3000:]
    try:
        yield SimpleNamespace(proc=proc, port=port, base=f"http://127.0.0.1:{port}",
                              argv=argv)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


# -- the Docker image ---------------------------------------------------------------------
def instructions(path: Path = DOCKERFILE) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of a Dockerfile, continuation lines joined."""
    out, buf = [], ""
    for line in path.read_text().splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        buf += " " + s.removesuffix("\\").strip()
        if not s.endswith("\\"):
            word, _, rest = buf.strip().partition(" ")
            out.append((word.upper(), rest.strip()))
            buf = ""
    return out


def runtime_stage() -> list[tuple[str, str]]:
    """The instructions of the image's last stage (the one that runs)."""
    ins = instructions()
    last_from = max(i for i, (w, _) in enumerate(ins) if w == "FROM")
    return ins[last_from:]


def image_env() -> dict[str, str]:
    """The runtime stage's ``ENV`` as a dict."""
    env = {}
    for word, rest in runtime_stage():
        if word == "ENV":
            for token in shlex.split(rest, comments=True):
                k, _, v = token.partition("=")
                env[k] = v
    return env


# -- benchmarks and accuracy --------------------------------------------------------------
def load_benchmark(name: str):
    """Import ``benchmarks/NAME.py`` as a module."""
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    path = REPO / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


ONE_TWO = ("planar", "soft_tip", "3d", "preshaped")
"""The families with one or two forces."""


def accuracy_summary(cases, families, method: str = "convex", frames: int = 20,
                     seed: int = 303, **kw):
    """Pooled scores (:class:`~rodforce.solver.evaluation.scoring.Summary`) of ``method``
    on ``frames`` frames per family at 0.1 mm noise; each family gets its own seed (the
    same seed would give every family the same force draws)."""
    from rodforce.solver.evaluation.runs import run_case
    from rodforce.solver.evaluation.scoring import Summary

    summ = Summary()
    for i, fam in enumerate(families):
        rng = np.random.default_rng(seed + 10 * i + 1)
        for case in cases(seed + 10 * i, frames, fam):
            _, score = run_case(case, case.noisy_points(0.1, rng), method=method, **kw)
            summ.add(score)
    return summ


def report(name: str, summ) -> None:
    """Print a summary's headline figures (shown with ``pytest -s``)."""
    print(f"{name}: count right {100 * summ.count_right_rate:.0f} %, position "
          f"{summ.mean_position_error():.2f} mm, rel >= 50 mN {summ.mean_relative_pct(50):.1f} %"
          f", |F| error {summ.mean_magnitude_error():.1f} mN over {len(summ.frames)} frames")


def problem_of_request(req: dict, index: int):
    """Frame ``index`` of a sequence request (dict) as a solver problem."""
    from rodforce.app.schemas import EstimateRequest

    shared = {k: v for k, v in req.items() if k not in ("frames", "tracking")}
    return EstimateRequest(**shared, centerline=req["frames"][index]["centerline"]).to_problem()


def without_timing(obj):
    """``obj`` (a reply, JSON) without its ``time_ms`` fields, at any depth: two runs of the
    same solve differ only there."""
    if isinstance(obj, dict):
        return {k: without_timing(v) for k, v in obj.items() if k != "time_ms"}
    if isinstance(obj, list):
        return [without_timing(v) for v in obj]
    return obj


# -- inputs shared by several test modules ------------------------------------------------
@functools.cache
def jtip_frame(radius_mm: float, force_mN: float = 10.0, s_force_mm: float = 60.0
               ) -> tuple[np.ndarray, np.ndarray]:
    """A 200 mm guidewire (EI 600 N·mm²) whose tip is a 180° J of ``radius_mm`` at rest,
    pushed by one contact force: (points, rest points), tip to base, mm (532 points)."""
    from rodforce.solver.simulate.rod import PointLoad, Rod, simulate

    arc = np.pi * radius_mm
    rod = Rod(length_mm=200.0, bending_stiffness_Nmm2=600.0, dim=2,
              rest_curvature_per_mm=[(0.0, 1 / radius_mm), (arc, 1 / radius_mm),
                                     (arc + 1.0, 0.0), (200.0, 0.0)])
    sim = simulate(rod, [PointLoad(s_force_mm, "contact", normal_mN=force_mN,
                                   tangential_mN=0.1 * force_mN)])
    rest = simulate(rod, [])
    assert sim.converged and rest.converged
    return sim.points_mm, rest.points_mm


def sequence_force(track_id: int, s: float, mag: float, ranges: bool = True) -> dict:
    """One force of a sequence reply: track ``track_id`` at ``s`` (mm) of ``mag`` (mN),
    with its 95 % intervals unless ``ranges`` is false (a known-position method's)."""
    return {"track_id": track_id, "s_mm": s, "magnitude_mN": mag, "ci95_mN": 5.0,
            "ci95_range_mN": [mag - 4.0, mag + 6.0] if ranges else None,
            "s_ci95_range_mm": [s - 1.0, s + 1.5] if ranges else None,
            "position_mm": [0.0, 0.0], "force_mN": [0.0, mag]}


def sequence_reply() -> dict:
    """A sequence reply (``/v1/estimate/sequence``): two tracks over 6 frames, track 2
    absent in frame 2, frame 3 not solved; track 1 from a known-position method in the
    last frame (no intervals)."""
    frames = []
    for i in range(6):
        base = {"index": i, "id": f"f{i}", "t_s": i / 15}
        if i == 3:
            frames.append({**base, "error": {"error": "invalid_request", "message": "x",
                                             "errors": [], "request_id": None}})
            continue
        forces = [sequence_force(1, 40.0 + 0.2 * i, 50.0 + i, ranges=i != 5)]
        if i != 2:
            forces.append(sequence_force(2, 110.0 - 0.3 * i, 90.0 + 2 * i))
        frames.append({**base, "forces": forces, "solver": {"method": "sequence"}})
    tracks = [{"track_id": t} for t in (1, 2)]
    return {"frames": frames, "tracks": tracks, "succeeded": 5, "failed": 1, "time_ms": 1.0}
