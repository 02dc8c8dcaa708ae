"""The Parquet tables (``forces``, ``frames``, ``errors``) and their atomic store."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import uuid
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import quote

if TYPE_CHECKING:
    import pyarrow as pa
from rodforce.app.reanalyze.common import TABLES, ReanalyzeError


def _schemas() -> dict[str, pa.Schema]:
    import pyarrow as pa

    f, i, s = pa.float64(), pa.int64(), pa.string()
    key = [("frame_index", i), ("frame_id", s)]
    return {
        "forces": pa.schema(key + [("t_s", f), ("force_index", pa.int32()), ("track_id", i)]
                            + [(c, f) for c in (
                                "s_mm", "s_ci95_lo_mm", "s_ci95_hi_mm", "position_x_mm",
                                "position_y_mm", "position_z_mm", "force_x_mN", "force_y_mN",
                                "force_z_mN", "magnitude_mN", "normal_mN", "tangential_mN",
                                "ci95_mN", "ci95_lo_mN", "ci95_hi_mN")]
                            + [("identifiable", pa.bool_())]),
        "frames": pa.schema(key + [
            ("t_s", f), ("ok", pa.bool_()), ("n_forces", pa.int32()),
            ("rms_residual_mm", f), ("max_residual_mm", f), ("noise_sigma_mm", f),
            ("point_noise_mm", f), ("point_order", s), ("solver_method", s),
            ("solver_backend", s), ("solver_status", s), ("solver_time_ms", f),
            ("solver_iterations", i), ("warnings", pa.list_(s)), ("error", s),
            ("error_message", s)]),
        "errors": pa.schema(key + [("field", s), ("message", s), ("type", s),
                                   ("error", s)]),
    }


def _xyz(values: list | None, n: int = 3) -> list:
    values = list(values or [])
    return values + [None] * (n - len(values))


def recording_rows(frames: list[dict], bad_lines: dict[int, str] | None = None,
                   problems: list[dict] | None = None) -> dict[str, list[dict]]:
    """The rows of the three tables for one recording's reply entries (``problems``:
    errors of the recording itself, ``frame_index`` null)."""
    bad_lines = bad_lines or {}
    rows: dict[str, list[dict]] = {t: [] for t in TABLES}
    for p in problems or []:
        rows["errors"].append({"frame_index": None, "frame_id": None, **{
            k: p.get(k, "") for k in ("field", "message", "type", "error")}})
    for fr in frames:
        i = int(fr["index"])
        key = {"frame_index": i, "frame_id": None if fr.get("id") is None else str(fr["id"])}
        if "error" in fr:
            err = fr["error"]
            entries = err.get("errors") or [{"field": "", "message": err.get("message", ""),
                                             "type": err.get("error", "")}]
            message = err.get("message", "")
            if i in bad_lines:
                entries = [{"field": f"frames[{i}]", "message": bad_lines[i],
                            "type": "json_invalid"}]
                message = f"frames[{i}]: {bad_lines[i]}"
            rows["frames"].append({**key, "t_s": fr.get("t_s"), "ok": False, "n_forces": 0,
                                   "warnings": [], "error": err.get("error"),
                                   "error_message": message})
            rows["errors"] += [{**key, "field": e.get("field", ""),
                                "message": e.get("message", ""), "type": e.get("type", ""),
                                "error": err.get("error")} for e in entries]
            continue
        fit, solver = fr["fit"], fr["solver"]
        rows["frames"].append({
            **key, "t_s": fr.get("t_s"), "ok": True, "n_forces": len(fr["forces"]),
            **{c: fit.get(c) for c in ("rms_residual_mm", "max_residual_mm",
                                       "noise_sigma_mm", "point_noise_mm", "point_order")},
            "solver_method": solver.get("method"), "solver_backend": solver.get("backend"),
            "solver_status": solver.get("status"), "solver_time_ms": solver.get("time_ms"),
            "solver_iterations": solver.get("iterations"),
            "warnings": list(fr.get("warnings", [])), "error": None, "error_message": None})
        for k, f in enumerate(fr["forces"]):
            px, py, pz = _xyz(f.get("position_mm"))
            fx, fy, fz = _xyz(f.get("force_mN"))
            clo, chi = _xyz(f.get("ci95_range_mN"), 2)
            slo, shi = _xyz(f.get("s_ci95_range_mm"), 2)
            rows["forces"].append({
                **key, "t_s": fr.get("t_s"), "force_index": k, "track_id": f.get("track_id"),
                "s_mm": f["s_mm"], "s_ci95_lo_mm": slo, "s_ci95_hi_mm": shi,
                "position_x_mm": px, "position_y_mm": py, "position_z_mm": pz,
                "force_x_mN": fx, "force_y_mN": fy, "force_z_mN": fz,
                "magnitude_mN": f["magnitude_mN"], "normal_mN": f["normal_mN"],
                "tangential_mN": f["tangential_mN"], "ci95_mN": f["ci95_mN"],
                "ci95_lo_mN": clo, "ci95_hi_mN": chi, "identifiable": f.get("identifiable")})
    return rows


def read_table(out: str | os.PathLike, table: str) -> pa.Table:
    """One output table (``forces``, ``frames`` or ``errors``) with ``recording`` read as
    a string (``pandas.read_parquet`` infers a type: a recording named ``001`` becomes 1)."""
    import pyarrow as pa
    import pyarrow.dataset as ds

    part = ds.partitioning(pa.schema([("recording", pa.string())]), flavor="hive")
    return ds.dataset(Path(out) / table, format="parquet", partitioning=part,
                      schema=_schemas()[table].append(pa.field("recording", pa.string()))
                      ).to_table()


class Store:
    """The output folder: per recording, three Parquet files and a manifest, each moved
    into place atomically (manifest last). Holds an exclusive lock on ``out/.lock``."""

    def __init__(self, out: Path) -> None:
        self.out = out
        out.mkdir(parents=True, exist_ok=True)
        self._lock = open(out / ".lock", "a+")  # noqa: SIM115 (held while the run lasts)
        try:
            import fcntl

            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:  # not POSIX: no lock
            pass
        except OSError:
            self._lock.close()
            raise ReanalyzeError(f"{out}: another reanalyze run is writing there") from None
        shutil.rmtree(out / ".tmp", ignore_errors=True)  # a crashed run's half-written files
        (out / ".tmp").mkdir()
        (out / "_manifests").mkdir(exist_ok=True)

    def close(self) -> None:
        shutil.rmtree(self.out / ".tmp", ignore_errors=True)
        self._lock.close()

    def _part(self, table: str, name: str) -> Path:
        return self.out / table / f"recording={quote(name, safe='')}" / "part-0.parquet"

    def _manifest_path(self, name: str) -> Path:
        return self.out / "_manifests" / f"{quote(name, safe='')}.json"

    def manifest(self, name: str) -> dict | None:
        try:
            return json.loads(self._manifest_path(name).read_text())
        except (OSError, ValueError):
            return None

    def finished(self, name: str, sha256: str, fingerprint: str) -> dict | None:
        """The manifest of ``name`` if it was finished from the same input and options."""
        m = self.manifest(name)
        if (m and m.get("status") == "done" and m.get("sha256") == sha256
                and m.get("fingerprint") == fingerprint
                and all(self._part(t, name).is_file() for t in TABLES)):
            return m
        return None

    def write(self, name: str, rows: dict[str, list[dict]], manifest: dict) -> None:
        """Replace the recording's files and manifest (the old manifest goes first, so a
        crash in between leaves the recording unfinished, never mixed)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        tmp = Path(tempfile.mkdtemp(dir=self.out / ".tmp"))
        schemas = _schemas()
        for t in TABLES:
            pq.write_table(pa.Table.from_pylist(rows[t], schema=schemas[t]), tmp / t)
            _fsync(tmp / t)
        (tmp / "manifest").write_text(json.dumps(manifest, indent=1))
        _fsync(tmp / "manifest")
        with contextlib.suppress(FileNotFoundError):
            os.remove(self._manifest_path(name))
        for t in TABLES:
            dest = self._part(t, name)
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(tmp / t, dest)
        os.replace(tmp / "manifest", self._manifest_path(name))
        shutil.rmtree(tmp, ignore_errors=True)

    def write_summary(self, summary: dict) -> None:
        tmp = self.out / ".tmp" / f"summary-{uuid.uuid4().hex}"
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
        os.replace(tmp, self.out / "summary.json")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
