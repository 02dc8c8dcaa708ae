"""Finding and reading the recordings: sequence requests, JSON Lines, single frames."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import ValidationError

from rodforce.app import errors
from rodforce.app.reanalyze.common import SUFFIXES, ReanalyzeError
from rodforce.app.sequence_schemas import SequenceRequest
from rodforce.errors import InputError


def find_inputs(paths: Iterable[str | os.PathLike], exclude: Path | None = None) -> list[Path]:
    """The input files: files as given, folders searched recursively for
    :data:`SUFFIXES` (hidden files and anything under ``exclude`` skipped), in order.

    Raises
    ------
    ReanalyzeError
        A path that does not exist, no file at all, or two files with one recording name.
    """
    paths = list(paths)
    found: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            for f in sorted(p.rglob("*")):
                rel = f.relative_to(p).parts
                if (f.is_file() and f.suffix.lower() in SUFFIXES
                        and not any(part.startswith(".") for part in rel)
                        and not (exclude and f.resolve().is_relative_to(exclude))):
                    found.append(f)
        elif p.is_file():
            found.append(p)
        else:
            raise ReanalyzeError(f"{raw}: no such file or folder")
    if not found:
        raise ReanalyzeError("no input files (" + ", ".join(SUFFIXES) + ") in "
                             + ", ".join(map(str, paths)))
    unique: dict[Path, Path] = {}
    for f in found:  # a file given twice counts once
        unique.setdefault(f.resolve(), f)
    by_name: dict[str, list[Path]] = {}
    for f in unique.values():
        by_name.setdefault(f.stem, []).append(f)
    clash = {n: fs for n, fs in by_name.items() if len(fs) > 1}
    if clash:
        n, fs = next(iter(clash.items()))
        raise ReanalyzeError(f"{len(clash)} recording name(s) used by more than one input, "
                             f"e.g. {n!r}: {', '.join(map(str, fs))}; rename one")
    return [fs[0] for fs in by_name.values()]


@dataclass
class Loaded:
    """One input file read and checked on the client."""

    name: str
    path: Path
    sha256: str
    kind: str  # "sequence" | "frame" | "invalid"
    data: dict | None = None  # the request (method override applied)
    body: SequenceRequest | None = None
    bad_lines: dict[int, str] = field(default_factory=dict)  # JSON Lines: frame -> why
    problems: list[dict] = field(default_factory=list)  # the recording's own errors

    @property
    def n_frames(self) -> int:
        return len(self.data["frames"]) if self.kind == "sequence" else int(self.kind == "frame")


def _jsonl(text: str) -> tuple[dict, dict[int, str]]:
    """A JSON Lines recording as a sequence request dict, and its unreadable lines."""
    lines = [(n, ln) for n, ln in enumerate(text.splitlines(), 1) if ln.strip()]
    if not lines:
        raise InputError("file", "empty: the first line must be {\"settings\": {...}}")
    n0, first = lines[0]
    try:
        head = json.loads(first)
    except json.JSONDecodeError as exc:
        raise InputError("file", f"line {n0} is not JSON: {exc}") from None
    if not isinstance(head, dict) or "settings" not in head or not isinstance(
            head["settings"], dict) or set(head) - {"settings", "type"}:
        raise InputError("settings", f"line {n0} must be {{\"settings\": {{...}}}}: the "
                         "shared part of a sequence request, as /v1/stream's first message")
    frames: list = []
    bad: dict[int, str] = {}
    for n, ln in lines[1:]:
        try:
            msg = json.loads(ln)
        except json.JSONDecodeError as exc:
            bad[len(frames)] = f"line {n} is not JSON: {exc}"
            frames.append(None)
            continue
        if isinstance(msg, dict) and msg.get("type") == "end":
            break
        if isinstance(msg, dict) and msg.get("type") == "frame":
            msg = {k: v for k, v in msg.items() if k != "type"}
        frames.append(msg)
    return {**head["settings"], "frames": frames}, bad


def _settings_line(text: str) -> bool:
    """Whether the first line of ``text`` is a JSON Lines settings header."""
    first = next((ln for ln in text.splitlines() if ln.strip()), "")
    try:
        head = json.loads(first)
    except json.JSONDecodeError:
        return False
    return isinstance(head, dict) and "settings" in head


def load_input(path: Path, method: str | None = None) -> Loaded:
    """Read and check one input file (the frames themselves are checked when solved)."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        return Loaded(path.stem, path, "", "invalid",
                      problems=[problem_entry("file", f"cannot be read: {exc}", "os_error")])
    rec = Loaded(path.stem, path, hashlib.sha256(raw).hexdigest(), "invalid")
    try:
        text = raw.decode("utf-8")
        if path.suffix.lower() in (".jsonl", ".ndjson"):
            data, rec.bad_lines = _jsonl(text)
        else:
            try:
                data = json.loads(text)
            except json.JSONDecodeError as exc:
                if not _settings_line(text):
                    raise InputError("file", f"not JSON: {exc}") from None
                data, rec.bad_lines = _jsonl(text)  # JSON Lines under another name
        if not isinstance(data, dict):
            raise InputError("file", "must be a JSON object: a sequence request, a frame, "
                             "or JSON Lines with a settings line first")
    except UnicodeDecodeError as exc:
        rec.problems = [problem_entry("file", f"not UTF-8 text: {exc}", "json_invalid")]
        return rec
    except InputError as exc:
        rec.problems = [problem_entry(exc.field, exc.problem, "json_invalid")]
        return rec
    if method is not None:
        data = {**data, "method": method}
    rec.data = data
    if "frames" not in data:
        rec.kind = "frame"
        return rec
    try:
        rec.body = SequenceRequest.model_validate(data)
    except ValidationError as exc:
        rec.problems = [{**e, "error": "invalid_request"}
                        for e in errors.field_errors(exc.errors())]
        return rec
    rec.kind = "sequence"
    return rec


def problem_entry(field_: str, message: str, type_: str, error: str = "invalid_request") -> dict:
    """One row of a recording's problems: field, message, type and error kind."""
    return {"field": field_, "message": message, "type": type_, "error": error}
