"""Run a benchmark on another revision of the code, in the same run (issue 23: "the baseline
re-run in the same run").

:func:`checkout` puts revision ``rev`` in a temporary git worktree and lays out an
importable ``rodforce`` package over it (the repository maps ``app/``, ``solver/`` and
``constraints/`` to ``rodforce.app``, ``rodforce.solver``, ``rodforce.constraints``; here
by symbolic links), and :func:`run_child` runs a script of *this* checkout with that
package first on ``sys.path`` and its working directory outside the repository, so the
child imports the other revision's code while the script (the frames, the timing, the
table) stays the same. The child must not put the repository root ahead of it on
``sys.path`` (``benchmarks/speed.py`` appends it).
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = {"app": "app", "solver": "solver", "constraints": "constraints"}
"""Subpackage of ``rodforce`` -> folder at the repository's top (pyproject's package-dir)."""


@contextlib.contextmanager
def checkout(rev: str) -> Iterator[Path]:
    """A directory holding an importable ``rodforce`` of revision ``rev``; removed after."""
    with tempfile.TemporaryDirectory(prefix="rodforce-baseline-") as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "--quiet",
                        str(tree), rev], check=True)
        try:
            pkg = Path(tmp) / "pkg" / "rodforce"
            pkg.mkdir(parents=True)
            for f in (tree / "rodforce").glob("*.py"):
                (pkg / f.name).symlink_to(f)
            for sub, folder in PACKAGES.items():
                (pkg / sub).symlink_to(tree / folder)
            yield pkg.parent
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force",
                            str(tree)], check=False)


def revision(rev: str) -> str:
    """The short commit id of ``rev``."""
    return subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", rev],
                          check=True, capture_output=True, text=True).stdout.strip()


def run_child(package_dir: Path, script: Path, argv: list[str]) -> dict:
    """Run ``script argv --json OUT`` against the code in ``package_dir``; its JSON."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.json"
        env = {**os.environ, "PYTHONPATH": str(package_dir)}
        subprocess.run([sys.executable, str(script), *argv, "--json", str(out)], cwd=tmp,
                       env=env, check=True)
        return json.loads(out.read_text())
