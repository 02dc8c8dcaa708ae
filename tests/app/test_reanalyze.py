"""``rodforce reanalyze``: recordings on real Dask clusters, Parquet rows equal to the routes'.

Fast tests: reading and naming the inputs, the chunk plan, the rows, the output folder's
atomic writes, a run whose inputs are all invalid (no cluster needed). Slow tests: a
``LocalCluster`` run compared with ``POST /v1/estimate/sequence`` and ``/v1/estimate``;
a ``dask scheduler`` with two ``dask worker`` processes on 127.0.0.1 (chunked recordings
equal to the whole ones, a worker killed mid-run, a run interrupted with SIGINT and
resumed); chunks joined exactly as the whole run.
"""

from __future__ import annotations

import copy
import functools
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from rodforce.app import reanalyze as ra  # noqa: E402
from rodforce.app.cli import main as cli_main  # noqa: E402
from rodforce.app.reanalyze import tables as ra_tables  # noqa: E402
from rodforce.app.reanalyze import tasks as ra_tasks  # noqa: E402
from tests.helpers import EXAMPLES  # noqa: E402

BLAS = {"OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
SCENARIOS = ("held_pushed", "advancing", "appearing", "withdrawing")


@functools.cache
def _request(scenario: str, n_frames: int = 6, window: int = 4) -> dict:
    from rodforce.solver.evaluation.sequences import make_sequences

    seq = make_sequences(40 + SCENARIOS.index(scenario), 1, scenario, n_frames=n_frames)[0]
    return seq.to_request(seq.noisy_frames(np.random.default_rng(n_frames)),
                          tracking={"window_frames": window})


def request(scenario: str, **kw) -> dict:
    return copy.deepcopy(_request(scenario, **kw))


def _write(path: Path, data) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def _jsonl(body: dict, bad_line: int | None = None) -> str:
    settings = {k: v for k, v in body.items() if k != "frames"}
    lines = [json.dumps({"settings": settings})]
    for i, f in enumerate(body["frames"]):
        lines.append("{not json" if i == bad_line else json.dumps({"type": "frame", **f}))
    return "\n".join(lines + ['{"type": "end"}']) + "\n"


def _rows(out: Path, drop: tuple[str, ...] = ("solver_time_ms",)) -> dict[str, list[dict]]:
    """Every table's rows, sorted, without the timing columns (row-for-row comparisons)."""
    tables = {}
    for t in ra.TABLES:
        rows = ra.read_table(out, t).to_pylist()
        for r in rows:
            for c in drop:
                r.pop(c, None)
        tables[t] = sorted(rows, key=lambda r: (r["recording"], -1 if r["frame_index"] is None
                                                else r["frame_index"], r.get("force_index", 0),
                                                r.get("field") or ""))
    return tables


def _of(rows: dict[str, list[dict]], names) -> dict[str, list[dict]]:
    return {t: [r for r in rs if r["recording"] in names] for t, rs in rows.items()}


# ---------------------------------------------------------------------- fast

def test_inputs_are_found_recursively_and_named_by_their_file(tmp_path):
    _write(tmp_path / "a" / "r1.json", {})
    _write(tmp_path / "a" / "deep" / "r2.jsonl", "")
    _write(tmp_path / "a" / ".hidden" / "r3.json", {})
    _write(tmp_path / "a" / "notes.txt", "")
    _write(tmp_path / "a" / "out" / "summary.json", {})  # the output folder itself
    found = ra.find_inputs([tmp_path / "a"], exclude=(tmp_path / "a" / "out").resolve())
    assert [p.name for p in found] == ["r2.jsonl", "r1.json"]
    with pytest.raises(ra.ReanalyzeError, match="no such file"):
        ra.find_inputs([tmp_path / "missing"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ra.ReanalyzeError, match="no input files"):
        ra.find_inputs([tmp_path / "empty"])
    _write(tmp_path / "b" / "r1.jsonl", "")
    with pytest.raises(ra.ReanalyzeError, match="'r1'"):
        ra.find_inputs([tmp_path / "a", tmp_path / "b"])


def test_the_input_kinds_and_their_errors(tmp_path):
    body = {"instrument": {"bending_stiffness_Nmm2": 600.0}, "tracking": {"window_frames": 2},
            "frames": [{"id": "a", "centerline": {"points": [[0, 0], [1, 0], [2, 0]]}}] * 2}
    rec = ra.load_input(_write(tmp_path / "seq.json", body), method="convex")
    assert (rec.kind, rec.name, rec.n_frames, rec.data["method"]) == ("sequence", "seq", 2,
                                                                     "convex")
    rec = ra.load_input(_write(tmp_path / "lines.jsonl", _jsonl(body, bad_line=1)))
    assert rec.kind == "sequence" and rec.n_frames == 2 and rec.data["frames"][1] is None
    assert "type" not in rec.data["frames"][0] and rec.bad_lines[1].startswith("line 3 ")
    # JSON Lines under a .json name is recognised by its settings line
    assert ra.load_input(_write(tmp_path / "lines2.json", _jsonl(body))).kind == "sequence"
    single = ra.load_input(EXAMPLES / "frame_unknown.json")
    assert single.kind == "frame" and single.n_frames == 1
    bad = ra.load_input(_write(tmp_path / "broken.json", '{"frames": ['))
    assert bad.kind == "invalid" and bad.problems[0]["field"] == "file"
    assert "not JSON" in bad.problems[0]["message"]
    wrong = ra.load_input(_write(tmp_path / "w.json", {**body, "tracking": {"window_frames": 0}}))
    assert wrong.kind == "invalid"
    assert [p["field"] for p in wrong.problems] == ["tracking.window_frames"]
    head = ra.load_input(_write(tmp_path / "h.jsonl", '{"frames": []}\n{}\n'))
    assert head.kind == "invalid" and head.problems[0]["field"] == "settings"
    assert ra.load_input(_write(tmp_path / "l.json", "[1, 2]")).problems[0]["field"] == "file"


def _reply_frames() -> list[dict]:
    force = {"s_mm": 10.0, "position_mm": [1.0, 2.0], "force_mN": [3.0, 4.0],
             "magnitude_mN": 5.0, "normal_mN": 5.0, "tangential_mN": 0.0, "ci95_mN": 1.0,
             "ci95_range_mN": [4.0, 6.0], "s_ci95_range_mm": [9.0, 11.0], "track_id": 1,
             "identifiable": True}
    ok = {"forces": [force, {**force, "track_id": None, "s_ci95_range_mm": None,
                             "identifiable": False,
                             "position_mm": [1.0, 2.0, 3.0], "force_mN": [3.0, 4.0, 0.0]}],
          "fit": {"rms_residual_mm": 0.1, "max_residual_mm": 0.3, "noise_sigma_mm": 0.1,
                  "point_noise_mm": 0.1, "point_order": "tip_to_base"},
          "solver": {"method": "sequence", "backend": "window-search", "status": "optimal",
                     "time_ms": 12.5, "iterations": 3}, "warnings": ["w"],
          "index": 0, "id": 7, "t_s": 0.0}
    bad = {"index": 1, "id": None, "t_s": 0.1, "error": {
        "error": "invalid_request", "message": "frames[1].centerline: x", "request_id": None,
        "errors": [{"field": "frames[1].centerline", "message": "x", "type": "missing"}]}}
    return [ok, bad, {**bad, "index": 2}]


def test_rows_of_a_reply():
    rows = ra.recording_rows(_reply_frames(), {2: "line 4 is not JSON: oops"},
                             [{"field": "f", "message": "m", "type": "t", "error": "e"}])
    f0, f1 = rows["forces"]
    assert (f0["frame_index"], f0["frame_id"], f0["force_index"], f0["track_id"]) == (0, "7", 0,
                                                                                      1)
    assert (f0["force_z_mN"], f0["ci95_lo_mN"], f0["s_ci95_hi_mm"]) == (None, 4.0, 11.0)
    assert (f1["force_z_mN"], f1["track_id"], f1["s_ci95_lo_mm"]) == (0.0, None, None)
    assert (f0["identifiable"], f1["identifiable"]) == (True, False)
    assert [r["ok"] for r in rows["frames"]] == [True, False, False]
    assert rows["frames"][0]["warnings"] == ["w"] and rows["frames"][0]["n_forces"] == 2
    errs = rows["errors"]
    assert errs[0]["frame_index"] is None and errs[0]["field"] == "f"
    assert (errs[1]["field"], errs[1]["type"]) == ("frames[1].centerline", "missing")
    assert (errs[2]["field"], errs[2]["message"]) == ("frames[2]", "line 4 is not JSON: oops")
    import pyarrow as pa

    for t, schema in ra_tables._schemas().items():  # the rows fit the schemas
        assert pa.Table.from_pylist(rows[t], schema=schema).num_rows == len(rows[t])


def test_the_output_folder_is_atomic_resumable_and_locked(tmp_path):
    out = tmp_path / "out"
    store = ra.Store(out)
    with pytest.raises(ra.ReanalyzeError, match="another reanalyze run"):
        ra.Store(out)
    rows = ra.recording_rows(_reply_frames())
    store.write("001", rows, {"status": "done", "sha256": "x", "fingerprint": "f"})
    assert store.finished("001", "x", "f") and not store.finished("001", "y", "f")
    assert not store.finished("001", "x", "g")
    # a crash between the files and the manifest: the recording is not finished
    (out / "_manifests" / "001.json").unlink()
    assert not store.finished("001", "x", "f")
    store.write("001", rows, {"status": "done", "sha256": "x", "fingerprint": "f"})
    store.close()
    (out / ".tmp" / "half").mkdir(parents=True)  # a crashed run's temp files go
    ra.Store(out).close()
    assert not (out / ".tmp").exists()
    # a numeric name stays a string; the files are plain hive-partitioned Parquet
    forces = ra.read_table(out, "forces")
    assert forces.column("recording").to_pylist() == ["001", "001"]
    assert (out / "forces" / "recording=001" / "part-0.parquet").is_file()
    assert ra.read_table(out, "errors").num_rows == 2


def test_a_run_of_invalid_inputs_only(tmp_path, capsys):
    _write(tmp_path / "in" / "broken.json", '{"frames": [')
    _write(tmp_path / "in" / "wrong.json", {"frames": [], "instrument": {}})
    out = tmp_path / "out"
    argv = ["reanalyze", str(tmp_path / "in"), "--out", str(out), "--quiet"]
    assert cli_main(argv) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["done"], summary["failed"], summary["exit_code"]) == (0, 2, 1)
    assert summary["versions"]["rodforce"] and summary["failed_recordings"] == ["broken",
                                                                                "wrong"]
    errs = ra.read_table(out, "errors").to_pylist()
    assert {e["recording"] for e in errs} == {"broken", "wrong"}
    assert {"frames", "instrument.bending_stiffness_Nmm2"} <= {e["field"] for e in errs}
    assert cli_main(argv) == 1  # failed recordings are tried again, and fail again
    assert json.loads((out / "summary.json").read_text())["skipped"] == 0
    # usage errors: exit 2 with the reason
    assert cli_main(["reanalyze", str(tmp_path / "nope"), "--out", str(out)]) == 2
    assert "no such file" in capsys.readouterr().err
    _write(tmp_path / "other" / "broken.json", "{}")
    assert cli_main(["reanalyze", str(tmp_path / "in"), str(tmp_path / "other"), "--out",
                     str(out)]) == 2
    assert "rename one" in capsys.readouterr().err


def test_the_library_exports_it_lazily():
    import rodforce

    assert "reanalyze" in rodforce.__all__ and rodforce.reanalyze is ra.reanalyze


# ---------------------------------------------------------------------- slow: fixtures

@pytest.fixture(scope="module")
def good_dir(tmp_path_factory) -> Path:
    """Four recordings (6 frames, centred window of 4) as sequence request files."""
    d = tmp_path_factory.mktemp("good")
    for s in SCENARIOS:
        _write(d / f"{s}.json", request(s))
    return d


@pytest.fixture(scope="module")
def mixed_dir(good_dir, tmp_path_factory) -> Path:
    """The four recordings plus: JSON Lines with a line that is not JSON, a recording
    with a bad frame, a single frame, a file that is not JSON, invalid settings."""
    d = tmp_path_factory.mktemp("mixed")
    for f in good_dir.iterdir():
        shutil.copy(f, d / f.name)
    _write(d / "lines.jsonl", _jsonl(request("held_pushed"), bad_line=2))
    bad = request("advancing")
    bad["frames"][1]["centerline"]["points"][0] = [0.0, "x"]
    _write(d / "bad_frame.json", bad)
    shutil.copy(EXAMPLES / "frame_unknown.json", d / "single.json")
    _write(d / "broken.json", '{"frames": [')
    _write(d / "bad_settings.json", {**request("appearing"), "tracking": {"window_frames": 0}})
    return d


@pytest.fixture(scope="module")
def local_run(mixed_dir, tmp_path_factory) -> tuple[Path, ra.Summary]:
    out = tmp_path_factory.mktemp("local") / "out"
    return out, ra.reanalyze([mixed_dir], out, workers=2, progress=False)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """``dask scheduler`` and two ``dask worker`` processes (no nanny: a killed worker
    stays dead) on 127.0.0.1, one BLAS thread each."""
    from distributed import Client

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = shutil.which("dask", path=str(Path(sys.executable).parent)) or shutil.which("dask")
    logs = tmp_path_factory.mktemp("dask-logs")
    env = {**os.environ, **BLAS}
    procs: list[subprocess.Popen] = []

    def start(*args: str) -> subprocess.Popen:
        log = open(logs / f"{len(procs)}.log", "w")  # noqa: SIM115 (closed with the process)
        p = subprocess.Popen([dask, *args], env=env, stdout=log, stderr=subprocess.STDOUT)
        procs.append(p)
        return p

    def add_worker() -> None:
        start("worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard", "--host",
              "127.0.0.1", "--local-directory", str(logs))

    start("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard")
    add_worker()
    add_worker()
    with Client(address, timeout="60s") as c:
        c.wait_for_workers(2, timeout=120)
    yield SimpleNamespace(address=address, add_worker=add_worker, logs=logs)
    for p in reversed(procs):  # the workers first: without a scheduler they linger
        p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@pytest.fixture(scope="module")
def clean_external(dask_cluster, good_dir, tmp_path_factory) -> Path:
    """The four recordings on the external cluster, each in two chunks of 3 frames."""
    out = tmp_path_factory.mktemp("external") / "out"
    s = ra.reanalyze(good_dir, out, scheduler=dask_cluster.address, workers=2, chunk_frames=3,
                     progress=False)
    assert (s.done, s.failed, s.tasks, s.exit_code) == (4, 0, 8, 0)
    return out


# ---------------------------------------------------------------------- slow: tests

def _post(client, path: str, body: dict) -> dict:
    r = client.post(path, json=body)
    assert r.status_code == 200, r.text
    return r.json()


def _expected(reply_frames: list[dict]) -> tuple[list[tuple], list[tuple]]:
    """(forces, frames) of a reply as tuples, mapped here independently of the module."""
    forces, frames = [], []
    for fr in reply_frames:
        if "error" in fr:
            frames.append((fr["index"], False, 0, None, None))
            continue
        frames.append((fr["index"], True, len(fr["forces"]), fr["fit"]["rms_residual_mm"],
                       fr["solver"]["method"]))
        for k, f in enumerate(fr["forces"]):
            forces.append((fr["index"], None if fr["id"] is None else str(fr["id"]), k,
                           f.get("track_id"), f["s_mm"], *f["force_mN"][:2],
                           f["magnitude_mN"], f["normal_mN"], f["tangential_mN"],
                           *f["ci95_range_mN"], *(f["s_ci95_range_mm"] or [None, None])))
    return forces, frames


def _actual(rows: dict[str, list[dict]], name: str) -> tuple[list[tuple], list[tuple]]:
    forces = [(r["frame_index"], r["frame_id"], r["force_index"], r["track_id"], r["s_mm"],
               r["force_x_mN"], r["force_y_mN"], r["magnitude_mN"], r["normal_mN"],
               r["tangential_mN"], r["ci95_lo_mN"], r["ci95_hi_mN"], r["s_ci95_lo_mm"],
               r["s_ci95_hi_mm"]) for r in rows["forces"] if r["recording"] == name]
    frames = [(r["frame_index"], r["ok"], r["n_forces"], r["rms_residual_mm"],
               r["solver_method"]) for r in rows["frames"] if r["recording"] == name]
    return forces, frames


@pytest.mark.slow
def test_a_local_cluster_run_equals_the_routes(local_run, mixed_dir, client):
    out, s = local_run
    assert (s.recordings, s.done, s.failed, s.exit_code) == (9, 7, 2, 1)
    assert sorted(s.failed_recordings) == ["bad_settings", "broken"]
    assert sorted(s.recordings_with_frame_errors) == ["bad_frame", "lines"]
    assert s.engine["workers"] == 2 and s.frames == 4 * 6 + 6 + 6 + 1
    rows = _rows(out)
    for name in ("held_pushed", "advancing", "bad_frame"):
        reply = _post(client, "/v1/estimate/sequence",
                      json.loads((mixed_dir / f"{name}.json").read_text()))
        assert _actual(rows, name) == _expected(reply["frames"]), name
    # JSON Lines: the line that is not JSON is a frame with an error, pooled without it
    body = request("held_pushed")
    body["frames"][2] = None
    reply = _post(client, "/v1/estimate/sequence", body)
    assert _actual(rows, "lines") == _expected(reply["frames"])
    # a single frame is answered as POST /v1/estimate answers it (no track id)
    one = _post(client, "/v1/estimate", json.loads((mixed_dir / "single.json").read_text()))
    assert _actual(rows, "single") == _expected([{**one, "index": 0, "id": None}])
    errs = {(r["recording"], r["frame_index"], r["field"]) for r in rows["errors"]}
    assert {("bad_frame", 1, "frames[1].centerline.points[0][1]"), ("lines", 2, "frames[2]"),
            ("bad_settings", None, "tracking.window_frames"), ("broken", None, "file")} == errs
    assert all(r["solver_status"] for r in rows["frames"] if r["ok"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["versions"]["distributed"] and summary["exit_code"] == 1


@pytest.mark.slow
def test_chunks_on_an_external_cluster_equal_whole_recordings(clean_external, local_run):
    """Two ``dask worker`` processes, each recording in two chunks joined on the client
    (tracks linked once): row for row the local cluster's whole recordings."""
    assert _rows(clean_external) == _of(_rows(local_run[0]), SCENARIOS)


@pytest.mark.slow
def test_a_worker_killed_mid_run_changes_nothing(dask_cluster, good_dir, clean_external,
                                                 tmp_path):
    from distributed import Client

    out = tmp_path / "out"
    result: dict = {}

    def run() -> None:
        result["summary"] = ra.reanalyze(good_dir, out, scheduler=dask_cluster.address,
                                         chunk_frames=3, progress=False)

    with Client(dask_cluster.address, timeout="30s") as mon:
        pids = mon.run(os.getpid)
        thread = threading.Thread(target=run)
        thread.start()
        victim, deadline = None, time.monotonic() + 120
        while victim is None and time.monotonic() < deadline:
            busy = [w for w, keys in mon.processing().items()
                    if any(str(k).startswith("reanalyze-") for k in keys)]
            victim = busy[0] if busy else None
            time.sleep(0.02)
        assert victim is not None, "no task ever ran"
        time.sleep(0.3)  # well into its solve
        os.kill(pids[victim], signal.SIGKILL)
        thread.join(300)
    dask_cluster.add_worker()  # for the tests after this one
    s = result["summary"]
    assert (s.done, s.failed, s.exit_code) == (4, 0, 0)
    assert _rows(out) == _rows(clean_external)


@pytest.mark.slow
def test_an_interrupted_run_resumes(dask_cluster, good_dir, clean_external, tmp_path):
    out = tmp_path / "out"
    argv = ["reanalyze", str(good_dir), "--out", str(out), "--scheduler",
            dask_cluster.address, "--chunk-frames", "3", "--quiet"]
    proc = subprocess.Popen([sys.executable, "-m", "rodforce.app.cli", *argv],
                            env={**os.environ, **BLAS}, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 180
    while proc.poll() is None and time.monotonic() < deadline and not list(
            (out / "_manifests").glob("*.json")):
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)  # Ctrl-C
    _, err = proc.communicate(timeout=120)
    finished = sorted(p.stem for p in (out / "_manifests").glob("*.json"))
    assert proc.returncode == 130, err
    assert "resume" in err and 1 <= len(finished) < 4
    assert json.loads((out / "summary.json").read_text())["interrupted"] is True
    # what a crash leaves: a recording's files without its manifest, temp files
    todo = next(s for s in SCENARIOS if s not in finished)
    part = out / "forces" / f"recording={todo}" / "part-0.parquet"
    part.parent.mkdir(parents=True, exist_ok=True)
    part.write_bytes(b"half-written")
    (out / ".tmp" / "x").mkdir(parents=True, exist_ok=True)
    assert cli_main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    assert (s["skipped"], s["done"], s["failed"]) == (len(finished), 4 - len(finished), 0)
    assert _rows(out) == _rows(clean_external)


@pytest.mark.slow
def test_chunks_join_exactly_when_their_context_reaches_back(tmp_path):
    """Chunks solved apart (each with the frames before it solved again for context) and
    linked once equal the whole recording, track ids included."""
    from rodforce.app.sequence_schemas import SequenceRequest
    from rodforce.app.sequences import run_sequence
    from rodforce.app.settings import Settings

    body = request("advancing", n_frames=10, window=4)
    settings = Settings.from_env(workers=1)
    svc = ra_tasks._worker_service(settings)
    whole = run_sequence(svc, SequenceRequest.model_validate(body))["frames"]
    rec = ra.load_input(_write(tmp_path / "r.json", body))
    tasks = ra.make_tasks(rec, settings, svc, chunk_frames=4, context=32)
    assert [(t.kind, t.first, t.lo, t.hi) for t in tasks] == [
        ("chunk", 0, 0, 3), ("chunk", 0, 3, 6), ("chunk", 0, 6, 10)]
    # the chunk path itself, certificates (window scores) included
    parts = []
    for t in tasks:
        frames, links = ra_tasks._solve_chunk(svc, t)
        parts.append({"frames": frames, "links": links})
    joined = ra.join_parts(parts, rec.body.tracking.max_drift_mm_per_frame)

    def strip(frames: list[dict]) -> list[dict]:
        out = []
        for f in frames:
            if "solver" in f:
                f = {**f, "solver": {k: v for k, v in f["solver"].items() if k != "time_ms"}}
            out.append(f)
        return out

    assert strip(joined) == strip(whole)
    by_task = ra.join_parts([ra.run_task(t) for t in tasks],
                            rec.body.tracking.max_drift_mm_per_frame)
    assert strip(by_task) == strip([ra_tasks._compact(f) for f in joined])
    assert {f["track_id"] for fr in joined for f in fr["forces"]}
