"""Static checks of docker/ and .dockerignore (no Docker engine runs here)."""

from __future__ import annotations

import fnmatch
import json
import re

from tests.helpers import REPO, instructions, runtime_stage

COMPOSE = (REPO / "docker" / "compose.yaml").read_text()


def test_dockerfile_is_multi_stage_slim_and_non_root():
    ins = instructions()
    froms = [rest for word, rest in ins if word == "FROM"]
    assert len(froms) >= 2 and any(" AS build" in f for f in froms)
    args = {rest.split("=")[0]: rest.split("=")[1] for word, rest in ins if word == "ARG"}
    assert re.fullmatch(r"python:3\.11-slim(-\w+)?", args["PYTHON_IMAGE"])
    stage = runtime_stage()
    user = [rest for word, rest in stage if word == "USER"]
    assert user and user[-1].split(":")[0] not in ("0", "root")
    words = [w for w, _ in stage]
    assert words.index("USER") < words.index("ENTRYPOINT")


def test_runtime_installs_offline_and_fetches_nothing():
    stage = runtime_stage()
    runs = " ".join(rest for word, rest in stage if word == "RUN")
    assert "--no-index" in runs and "--find-links=/wheels" in runs
    text = " ".join(rest for _, rest in stage)
    for tool in ("curl ", "wget ", "git clone", "pip download"):
        assert tool not in text, tool
    # Debian packages at build time only, and only the shared libraries the wheels need.
    apt = re.findall(r"apt-get install ([^&]*)", text)
    assert [a.split() for a in apt] == [["-y", "--no-install-recommends", "libgomp1"]]
    health = dict(stage)["HEALTHCHECK"]
    assert "/healthz" in health and '"python"' in health


def _ignored(path: str, patterns: list[str]) -> bool:
    """Docker's rule: the last matching pattern wins, ``!`` re-includes."""
    ignored = False
    for pat in patterns:
        neg = pat.startswith("!")
        p = pat[1:] if neg else pat
        p = p.rstrip("/")
        if fnmatch.fnmatch(path, p) or fnmatch.fnmatch(path, p + "/*") or (
                p.startswith("**/") and fnmatch.fnmatch(path.split("/")[-1], p[3:])):
            ignored = not neg
    return ignored


def test_every_copied_file_exists_and_is_in_the_build_context():
    patterns = [ln.strip() for ln in (REPO / ".dockerignore").read_text().splitlines()
                if ln.strip() and not ln.startswith("#")]
    sources = []
    for word, rest in instructions():
        if word == "COPY" and "--from" not in rest:
            parts = [p for p in rest.split() if not p.startswith("--")]
            sources += parts[:-1]
    assert "pyproject.toml" in sources and "examples/frame_known.json" in sources
    assert {"rodforce", "app", "solver", "constraints", "docker/smoke.py"} <= set(sources)
    for src in sources:
        assert (REPO / src).exists(), src
        assert not _ignored(src, patterns), src
        for f in (REPO / src).rglob("*.py") if (REPO / src).is_dir() else []:
            rel = f.relative_to(REPO).as_posix()
            assert not _ignored(rel, patterns), rel
    assert _ignored(".venv/bin/python", patterns) and _ignored("tests/app/x.py", patterns)
    assert _ignored("app/__pycache__/x.pyc", patterns)


def test_compose_is_locked_down():
    for needle in ("read_only: true", "no-new-privileges:true", "- ALL", "cap_drop:",
                   "tmpfs:", "- /tmp", "healthcheck:", "dockerfile: docker/Dockerfile",
                   "context: ..", 'user: "10001:10001"'):
        assert needle in COMPOSE, needle
    test_line = next(ln for ln in COMPOSE.splitlines() if "test:" in ln)
    argv = json.loads(test_line.split("test:", 1)[1])
    assert argv[:2] == ["CMD", "python"]


import pytest  # noqa: E402


@pytest.mark.slow
def test_the_image_smoke_test_passes_here():
    """The build-time smoke test (every listed solver answers the example itself) runs
    as the image runs it."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, str(REPO / "docker" / "smoke.py"),
                           str(REPO / "examples" / "frame_unknown.json")],
                          capture_output=True, text=True, timeout=600, check=False)
    lines = [json.loads(ln) for ln in proc.stdout.splitlines()]
    assert proc.returncode == 0, proc.stdout + proc.stderr
    solves = {ln["solve"] for ln in lines}
    assert {"convex/clarabel", "convex/osqp", "global/exact"} <= solves
    assert all(ln["ok"] for ln in lines)
