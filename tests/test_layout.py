"""The layout's contracts: one-way imports, no cycles, every subpackage installed.

The import graph is read from the source (every ``import``, module-level or inside a
function, ``TYPE_CHECKING`` blocks excepted), with the folders mapped as installed:
``app/`` -> ``rodforce.app``, ``solver/`` -> ``rodforce.solver``, ``constraints/`` ->
``rodforce.constraints``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"rodforce": "rodforce", "app": "rodforce.app", "solver": "rodforce.solver",
           "constraints": "rodforce.constraints"}
# Higher may import lower, never the reverse; "|" separates independent siblings.
TOP_LAYERS = ["rodforce.api|rodforce.app", "rodforce.solver", "rodforce.constraints",
              "rodforce.errors"]
SOLVER_LAYERS = ["evaluation", "methods", "search", "fit", "uncertainty", "model", "problem",
                 "checks"]
FORBIDDEN = {
    # the simulator validates the linear model, so it must share no code with it
    "rodforce.solver.simulate": ["rodforce.solver.model", "rodforce.solver.fit",
                                 "rodforce.solver.search", "rodforce.solver.methods",
                                 "rodforce.solver.uncertainty", "rodforce.solver.problem",
                                 "rodforce.constraints"],
    # ground truth is for tests and benchmarks only
    "rodforce.app": ["rodforce.solver.evaluation"],
    "rodforce.api": ["rodforce.solver.evaluation"],
}


def modules() -> dict[str, Path]:
    out = {}
    for folder, package in FOLDERS.items():
        for path in (ROOT / folder).rglob("*.py"):
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            parts = parts[:-1] if parts[-1] == "__init__" else parts
            out[".".join((package, *parts))] = path
    return out


def _type_checking_lines(tree: ast.AST) -> set[int]:
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in node.body:
                lines.update(range(sub.lineno, (sub.end_lineno or sub.lineno) + 1))
    return lines


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The project modules ``name`` imports (a name imported from a package counts as
    the submodule when there is one)."""
    tree = ast.parse(path.read_text())
    skip = _type_checking_lines(tree)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if getattr(node, "lineno", None) in skip:
            continue
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)
    return {m for m in found if m in known and m != name}


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    mods = modules()
    return {name: imports_of(name, path, set(mods)) for name, path in mods.items()}


def _inside(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _layer_violations(graph, layers: list[str]) -> list[str]:
    rank = {}
    for i, layer in enumerate(layers):
        for member in layer.split("|"):
            rank[member] = i

    def level(m: str):
        hits = [(len(p), r) for p, r in rank.items() if _inside(m, p)]
        return max(hits)[1] if hits else None

    bad = []
    for src, targets in graph.items():
        ls = level(src)
        for dst in targets:
            ld = level(dst)
            if ls is not None and ld is not None and ld < ls:
                bad.append(f"{src} imports {dst}")
            if ls is not None and ld == ls and "|" in layers[ls]:
                same = [p for p in layers[ls].split("|") if _inside(src, p)]
                if same and not _inside(dst, same[0]):
                    bad.append(f"{src} imports its sibling {dst}")
    return bad


def test_app_over_solver_over_constraints(graph) -> None:
    assert _layer_violations(graph, TOP_LAYERS) == []


def test_solver_layers(graph) -> None:
    layers = [f"rodforce.solver.{name}" for name in SOLVER_LAYERS]
    assert _layer_violations(graph, layers) == []


@pytest.mark.parametrize("source", sorted(FORBIDDEN))
def test_forbidden_imports(graph, source: str) -> None:
    bad = [f"{src} imports {dst}" for src, targets in graph.items() if _inside(src, source)
           for dst in targets for f in FORBIDDEN[source] if _inside(dst, f)]
    assert bad == []


def test_no_import_cycles(graph) -> None:
    """No module reaches itself through its imports (a package's ``__init__`` that
    re-exports its own submodules is not a cycle of the code)."""
    edges = {m: {t for t in ts if not _inside(m, t)} for m, ts in graph.items()}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for t in sorted(edges.get(m, ())):
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t, [*stack, t])
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m, [m])
    assert cycles == []


def test_the_contracts_see_a_violation() -> None:
    fake = {"rodforce.constraints.set": {"rodforce.solver.problem"},
            "rodforce.solver.problem": set()}
    assert _layer_violations(fake, TOP_LAYERS) == [
        "rodforce.constraints.set imports rodforce.solver.problem"]


def test_every_subpackage_is_installed() -> None:
    """pyproject's explicit package list must name every folder with an ``__init__``,
    or the wheel silently lacks it."""
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())
                 ["tool"]["setuptools"]["packages"])
    found = {name for name, path in modules().items() if path.name == "__init__.py"}
    assert found == listed
