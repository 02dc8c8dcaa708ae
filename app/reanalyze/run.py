"""The run: the Dask engine, progress, resuming, the summary; :func:`reanalyze`."""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import math
import os
import platform
import sys
import time
import uuid
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import quote

from rodforce.app.service import Service
from rodforce.app.settings import Settings

if TYPE_CHECKING:
    from distributed import Client
from rodforce.app.reanalyze.common import (
    BLAS_ENV,
    DEFAULT_CHUNK_CONTEXT,
    DEFAULT_CHUNK_FRAMES,
    METHODS,
    ReanalyzeError,
    package_version,
)
from rodforce.app.reanalyze.inputs import Loaded, find_inputs, load_input, problem_entry
from rodforce.app.reanalyze.tables import Store, recording_rows
from rodforce.app.reanalyze.tasks import join_parts, make_tasks, run_task, worker_info


@dataclass
class Summary:
    """What a run did (also ``out/summary.json``).

    Recordings: ``done`` (solved now; some of their frames may have failed), ``skipped``
    (finished by an earlier run with the same input and options), ``failed`` (unreadable,
    invalid settings, or its task failed: tried again by the next run). ``frames``,
    ``frames_failed``, ``forces``, ``error_rows``: rows of every input's recording, the
    skipped ones included. ``solve_wall_s`` (s): first submission to last write;
    ``worker_busy_s`` (s): time the workers spent inside tasks; ``frames_per_s``: frames
    solved now over ``solve_wall_s``. ``stopped``: why the run could not go on (a
    :class:`ReanalyzeError`). ``exit_code``: 0 every frame of every input solved, 1 some
    recording or frame failed, 2 stopped, 130 interrupted.
    """

    out: str
    recordings: int = 0
    done: int = 0
    skipped: int = 0
    failed: int = 0
    tasks: int = 0
    frames: int = 0
    frames_failed: int = 0
    forces: int = 0
    error_rows: int = 0
    frames_solved_now: int = 0
    wall_s: float = 0.0
    solve_wall_s: float = 0.0
    worker_busy_s: float = 0.0
    frames_per_s: float = 0.0
    interrupted: bool = False
    stopped: str | None = None
    exit_code: int = 0
    failed_recordings: list[str] = field(default_factory=list)
    recordings_with_frame_errors: list[str] = field(default_factory=list)
    engine: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)
    versions: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _versions() -> dict:
    return {"python": platform.python_version(),
            **{p: package_version(p) for p in ("rodforce", "numpy", "scipy", "cvxpy", "pydantic",
                                        "dask", "distributed", "pyarrow")}}


def _fingerprint(settings: Settings, options: dict) -> str:
    """What the results depend on besides the input: options, limits, version."""
    key = {"options": options, "version": package_version("rodforce"),
           "limits": {k: getattr(settings, k) for k in ("max_nodes", "max_grid_candidates",
                                                         "max_time_limit_ms")}}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


class Progress:
    """One terminal line: tasks done, frames/s, ETA (every 10 s when not a terminal)."""

    def __init__(self, tasks: int, frames: int, enabled: bool) -> None:
        self.tasks, self.frames, self.enabled = tasks, frames, enabled
        self.tty = enabled and sys.stderr.isatty()
        self.t0 = self.last = time.perf_counter()
        self.width = 0

    def update(self, tasks_done: int, frames_done: int, final: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not (self.tty or final or now - self.last >= 10.0):
            return
        self.last = now
        rate = frames_done / max(now - self.t0, 1e-9)
        left = (self.frames - frames_done) / rate if rate > 0 else math.inf
        eta = "--" if not math.isfinite(left) else time.strftime("%H:%M:%S", time.gmtime(left))
        line = (f"reanalyze: {tasks_done}/{self.tasks} tasks, {frames_done}/{self.frames} "
                f"frames, {rate:.1f} frames/s, ETA {eta}")
        if self.tty:
            sys.stderr.write("\r" + line.ljust(self.width) + ("\n" if final else ""))
            self.width = len(line)
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()


def _engine(scheduler: str | None, workers: int | None, quiet: bool
            ) -> tuple[Client, Any, dict]:
    """A client of the scheduler at ``scheduler`` (waiting for ``workers`` workers, at
    least one), or of a new ``LocalCluster`` with ``workers`` (default: the cores)
    single-threaded worker processes: ``(client, cluster or None, description)``."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise ReanalyzeError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            client.wait_for_workers(max(workers or 1, 1), timeout=120)
        except TimeoutError:
            client.close()
            raise ReanalyzeError(f"--scheduler {scheduler}: fewer than {workers or 1} "
                                 "worker(s) connected within 120 s") from None
        return client, None, {"scheduler": scheduler}
    from rodforce.app.settings import available_cores

    n = workers or available_cores()
    if not quiet:
        print(f"reanalyze: starting {n} local worker process(es)", file=sys.stderr)
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR,
                           env=dict(BLAS_ENV))
    return Client(cluster), cluster, {"scheduler": "local", "local_workers": n}


def reanalyze(inputs: Sequence[str | os.PathLike] | str | os.PathLike,
              out: str | os.PathLike, *, scheduler: str | None = None,
              workers: int | None = None, method: str | None = None,
              chunk_frames: int = DEFAULT_CHUNK_FRAMES,
              chunk_context: int = DEFAULT_CHUNK_CONTEXT, redo: bool = False,
              progress: bool = True, client: Client | None = None) -> Summary:
    """Solve recorded runs on a Dask cluster and write their results as Parquet.

    Parameters
    ----------
    inputs : path or sequence of paths
        Sequence requests (JSON), JSON Lines recordings, single frames, or folders of them.
    out : path
        Output folder (created); a rerun with the same folder skips finished recordings.
    scheduler : str, optional
        Address of a running scheduler (``tcp://host:8786``). Default: a ``LocalCluster``.
    workers : int, optional
        Local worker processes (default: one per core), or with ``scheduler`` the workers
        to wait for before starting (default 1).
    method : {"auto", "known", "paper", "convex", "global"}, optional
        Overrides every input's ``method``.
    chunk_frames : int
        A pooled recording with more frames is split into chunks (0: never).
    chunk_context : int
        Frames solved before each chunk and discarded.
    redo : bool
        Solve finished recordings again.
    progress : bool
        A progress line on stderr.
    client : distributed.Client, optional
        Use this client (its cluster) instead of ``scheduler`` / a local cluster.

    Returns
    -------
    Summary
        The counts (also written to ``out/summary.json``); ``exit_code`` 0 when nothing
        failed.

    Raises
    ------
    ReanalyzeError
        The run could not start (see the class). ``KeyboardInterrupt`` is re-raised after
        the finished recordings and ``summary.json`` are written.
    """
    t_start = time.perf_counter()
    if method is not None and method not in METHODS:
        raise ReanalyzeError(f"--method: must be one of {', '.join(METHODS)}, got {method!r}")
    if chunk_context < 0:
        raise ReanalyzeError("--chunk-context: must be >= 0")
    if workers is not None and workers < 1:
        raise ReanalyzeError(f"--workers: must be >= 1, got {workers}")
    out = Path(out).resolve()
    paths = find_inputs([inputs] if isinstance(inputs, str | os.PathLike) else inputs,
                        exclude=out)
    try:
        settings = Settings.from_env(workers=1)
    except ValueError as exc:
        raise ReanalyzeError(str(exc)) from None
    numeric = [p.stem for p in paths if _numeric(p.stem)]
    if numeric and progress:
        print(f"reanalyze: note: recording names like {numeric[0]!r} read back as numbers "
              "with pandas or polars unless told that 'recording' is a string "
              "(docs/reanalyze.md; rodforce.app.reanalyze.read_table does)", file=sys.stderr)
    options = {"method": method, "chunk_frames": chunk_frames, "chunk_context": chunk_context}
    fp = _fingerprint(settings, options)
    store = Store(out)
    summary = Summary(str(out), recordings=len(paths), options=options, versions=_versions())
    run = _Run(store, summary, fp)
    todo: list[tuple[Path, int]] = []
    try:
        for p in paths:
            rec = load_input(p, method)
            m = None if redo else store.finished(rec.name, rec.sha256, fp)
            if m is not None:
                summary.skipped += 1
                run.count(rec.name, m)
            elif rec.kind == "invalid":
                run.finish(rec, [], [], failed=True)
            else:
                todo.append((p, rec.n_frames))
        if progress and summary.skipped:
            print(f"reanalyze: {summary.skipped} recording(s) finished earlier: skipped",
                  file=sys.stderr)
        if todo:
            run.solve(todo, method, settings, chunk_frames, chunk_context, scheduler,
                      workers, progress, client)
    except KeyboardInterrupt:
        summary.interrupted = True
        raise
    except ReanalyzeError as exc:
        summary.stopped = str(exc)
        raise
    finally:
        summary.wall_s = round(time.perf_counter() - t_start, 3)
        failed = summary.failed or summary.frames_failed
        summary.exit_code = (130 if summary.interrupted else 2 if summary.stopped
                             else int(bool(failed)))
        store.write_summary(summary.to_dict())
        store.close()
    return summary


def _numeric(name: str) -> bool:
    try:
        float(name)
    except ValueError:
        return False
    return True


class _Run:
    """The state of one run: counts, results of recordings still in parts."""

    def __init__(self, store: Store, summary: Summary, fingerprint: str) -> None:
        self.store, self.summary, self.fp = store, summary, fingerprint

    def count(self, name: str, m: dict) -> None:
        s = self.summary
        s.frames += m["frames"]
        s.frames_failed += m["frames_failed"]
        s.forces += m["forces"]
        s.error_rows += m["errors"]
        if m["status"] != "done":
            s.failed_recordings.append(name)
        elif m["frames_failed"]:
            s.recordings_with_frame_errors.append(name)

    def finish(self, rec: Loaded, frames: list[dict], problems: list[dict], failed: bool,
               parts: int = 1) -> None:
        """Write one recording (its rows, or its errors when it failed as a whole)."""
        rows = recording_rows(frames, rec.bad_lines, problems or rec.problems)
        n_failed = sum(1 for r in rows["frames"] if not r["ok"])
        m = {"recording": rec.name, "input": str(rec.path), "sha256": rec.sha256,
             "fingerprint": self.fp, "status": "failed" if failed else "done",
             "frames": len(rows["frames"]), "frames_failed": n_failed,
             "forces": len(rows["forces"]), "errors": len(rows["errors"]), "tasks": parts,
             "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
             "rodforce": package_version("rodforce")}
        self.store.write(rec.name, rows, m)
        self.summary.failed += int(failed)
        self.summary.done += int(not failed)
        self.count(rec.name, m)

    def solve(self, todo: list[tuple[Path, int]], method: str | None, settings: Settings,
              chunk_frames: int, context: int, scheduler: str | None, workers: int | None,
              progress: bool, client: Client | None) -> None:
        from distributed import as_completed

        own = client is None
        cluster = None
        if own:
            client, cluster, engine = _engine(scheduler, workers, not progress)
        else:
            engine = {"scheduler": getattr(client.scheduler, "address", "client")}
        try:
            info = client.run(worker_info)
        except Exception as exc:
            if own:
                client.close()
                if cluster is not None:
                    cluster.close()
            raise ReanalyzeError(f"the workers cannot run rodforce ({type(exc).__name__}: "
                                 f"{exc}); install rodforce[service,reanalyze] there") from None
        mine = package_version("rodforce")
        other = sorted({w["rodforce"] for w in info.values()} - {mine})
        if other:
            warnings.warn(f"workers run rodforce {', '.join(other)}, this client {mine}: "
                          "results may differ from this version's", stacklevel=3)
        engine.update(workers=len(info), threads=sum(
            w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()))
        self.summary.engine = engine
        svc = Service(settings, logging.getLogger("rodforce.reanalyze"))
        todo = sorted(todo, key=lambda t: -t[1])  # longest first: the shortest makespan
        bar = Progress(len(todo), sum(n for _, n in todo), progress)
        limit = {"tasks": max(4, 2 * engine["threads"]), "at": time.perf_counter()}
        ac = as_completed()
        state: dict[str, dict] = {}  # recording -> {"rec", "tasks", "parts"}
        futures = {}
        tasks_total, tasks_done, frames_done, busy = 0, 0, 0, 0.0
        t0 = time.perf_counter()
        queue = list(todo)
        run_id = uuid.uuid4().hex[:8]

        def top_up() -> None:
            """Submit recordings while fewer than two tasks per worker thread are out
            (the thread count is read again every 10 s: workers may join or leave)."""
            nonlocal tasks_total
            if time.perf_counter() - limit["at"] > 10.0:
                with contextlib.suppress(Exception):
                    limit["tasks"] = max(4, 2 * sum(client.nthreads().values()))
                limit["at"] = time.perf_counter()
            while queue and len(futures) < limit["tasks"]:
                path, _ = queue.pop(0)
                rec = load_input(path, method)  # read again: only the tasks in flight held
                if rec.kind == "invalid":  # changed since the scan
                    self.finish(rec, [], [], failed=True)
                    continue
                tasks = make_tasks(rec, settings, svc, chunk_frames, context)
                state[rec.name] = {"rec": rec, "tasks": tasks, "parts": {}}
                tasks_total += len(tasks) - 1
                bar.tasks = len(todo) + tasks_total
                for t in tasks:
                    key = f"reanalyze-{run_id}-{quote(t.recording, safe='')}-{t.part}"
                    fut = client.submit(run_task, t, key=key, pure=False)
                    futures[fut.key] = (fut, t)
                    ac.add(fut)

        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=".*[Ll]arge graph.*")
                top_up()
                for fut in ac:
                    _, task = futures.pop(fut.key)
                    st = state[task.recording]
                    try:
                        st["parts"][task.part] = part = fut.result()
                        busy += part["task_s"]
                    except Exception as exc:  # the worker died too often, or a bug
                        st["parts"][task.part] = {"error": [_task_failure(exc)], "frames": []}
                    tasks_done += 1
                    frames_done += task.n_out
                    if len(st["parts"]) == len(st["tasks"]):
                        self._finish_parts(state.pop(task.recording))
                    bar.update(tasks_done, frames_done)
                    top_up()
        finally:
            self.summary.tasks = tasks_done
            self.summary.frames_solved_now = frames_done
            self.summary.solve_wall_s = round(time.perf_counter() - t0, 3)
            self.summary.worker_busy_s = round(busy, 3)
            self.summary.frames_per_s = round(frames_done / max(time.perf_counter() - t0,
                                                                1e-9), 3)
            bar.update(tasks_done, frames_done, final=True)
            if futures:  # interrupted: the cluster may stop these
                with contextlib.suppress(Exception):
                    client.cancel([f for f, _ in futures.values()])
            if own:
                client.close()
                if cluster is not None:
                    cluster.close()

    def _finish_parts(self, st: dict) -> None:
        parts = [st["parts"][j] for j in range(len(st["tasks"]))]
        problems = [e for p in parts for e in p.get("error") or []]
        if problems:
            self.finish(st["rec"], [], problems, failed=True, parts=len(parts))
        else:
            chunked = st["tasks"][0].kind == "chunk"
            drift = st["rec"].body.tracking.max_drift_mm_per_frame if chunked else None
            frames = join_parts(parts, drift)
            self.finish(st["rec"], frames, [], failed=False, parts=len(parts))


def _task_failure(exc: BaseException) -> dict:
    from distributed import KilledWorker

    if isinstance(exc, KilledWorker):
        return problem_entry("", "its workers died while solving it (out of memory?); a rerun "
                        "tries it again", "worker_died", "task_failed")
    return problem_entry("", f"{type(exc).__name__}: {exc}", "internal_error", "internal_error")
