"""The layering rule of docs/architecture.md, checked by reading every import of the package.

Imports point down: a module imports from its own layer or a lower one, never a higher one;
``agents`` and ``dynamics`` share a layer but do not import each other (agents take a
``ModelEnvLike`` protocol); ``probes`` (tools that look at the engine) sit above them, so the
engine never imports them; ``store`` imports nothing of the project outside itself.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "domain_pipe"

# bottom first; a package's rank is its layer
LAYERS: tuple[tuple[str, ...], ...] = (
    ("store",),
    ("core",),
    ("envs",),
    ("data",),
    ("agents", "dynamics"),
    ("probes",),
    ("report",),
    ("stages",),
    ("orchestration",),
    ("cli",),
)
RANK = {package: rank for rank, packages in enumerate(LAYERS) for package in packages}
SIBLINGS_APART = {("agents", "dynamics"), ("dynamics", "agents")}


def _module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, root: Path) -> set[str]:
    """Absolute names of the project modules a file imports, at any depth (function bodies and
    TYPE_CHECKING blocks included)."""
    found = set()
    for name, names in _import_statements(path, _module_name(path, root)):
        found.add(name)
        if name == "domain_pipe" and names:  # from domain_pipe import cli
            found.update(f"domain_pipe.{alias}" for alias in names)
    return {n for n in found if n.startswith("domain_pipe.")}


def _import_statements(path: Path, module: str) -> Iterator[tuple[str, list[str] | None]]:
    """Each import of a file as (the absolute module it names, the names ``from`` takes from
    it, or None for ``import m``), relative imports resolved against ``module``."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, None
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            yield name, [alias.name for alias in node.names]


def _layer_of(module: str) -> str:
    return module.split(".")[1]


def layer_violations(root: Path = PACKAGE) -> list[str]:
    """Every import that breaks the rule, as ``importer -> imported (why)``."""
    problems = []
    for path in sorted(root.rglob("*.py")):
        importer = _module_name(path, root)
        if importer == "domain_pipe":
            continue
        own = _layer_of(importer)
        if own not in RANK:
            problems.append(f"{importer}: not in any layer of LAYERS")
            continue
        for imported in sorted(_imports(path, root)):
            other = _layer_of(imported)
            if other not in RANK:
                problems.append(f"{importer} -> {imported} (not in any layer)")
            elif RANK[other] > RANK[own]:
                problems.append(f"{importer} -> {imported} (imports a higher layer)")
            elif (own, other) in SIBLINGS_APART:
                problems.append(f"{importer} -> {imported} (agents and dynamics stay apart)")
    return problems


def test_every_import_points_down() -> None:
    assert layer_violations() == []


def test_every_package_has_a_layer() -> None:
    packages = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    assert packages == set(RANK)
    top_level = sorted(p.name for p in PACKAGE.glob("*.py") if p.name != "__init__.py")
    assert top_level == [], f"top-level modules hide their layer: {top_level}"


@pytest.mark.parametrize(
    ("importer", "source", "why"),
    [
        ("store/x.py", "from domain_pipe.core.errors import UserError\n", "higher layer"),
        ("data/x.py", "def f():\n    from domain_pipe.stages import fit_model\n", "higher layer"),
        ("agents/x.py", "from domain_pipe.dynamics.ensemble import X\n", "stay apart"),
        ("stages/x.py", "from ..cli import ui\n", "higher layer"),
        ("agents/x.py", "from domain_pipe.data.batch import TransitionBatch\n", None),
    ],
)
def test_a_planted_import_is_caught(tmp_path: Path, importer: str, source: str, why) -> None:
    root = tmp_path / "domain_pipe"
    for package in RANK:
        (root / package).mkdir(parents=True)
        (root / package / "__init__.py").write_text("")
    (root / "__init__.py").write_text("")
    (root / importer).write_text(source)
    problems = layer_violations(root)
    if why is None:
        assert problems == []
    else:
        assert len(problems) == 1 and why in problems[0], problems


# Import circles, TYPE_CHECKING and function-level imports included. The type-only circle of
# model_based, penalty_readings, seed_stack and sac went with issue 43 (agents/protocols.py holds
# the types both sides name, docs/architecture.md "The house"), so the list is empty: any circle
# fails here.
KNOWN_CIRCLES: list[set[str]] = []


def _module_graph(root: Path) -> dict[str, set[str]]:
    """{module: the project modules it imports}; ``from a import b`` counts as importing
    ``a.b`` where that is a module (a package's submodule is not the package itself)."""
    files = {_module_name(path, root): path for path in sorted(root.rglob("*.py"))}
    graph = {}
    for name, path in files.items():
        found = set()
        for module, names in _import_statements(path, name):
            subs = [f"{module}.{alias}" for alias in names or ()]
            found.update([s for s in subs if s in files] or [module])
        graph[name] = {m for m in found if m in files and m != name}
    return graph


def import_circles(root: Path = PACKAGE) -> list[set[str]]:
    """The strongly connected sets of more than one module (Tarjan), in the import graph."""
    graph, index, low, stack, on_stack, circles = _module_graph(root), {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            circle = set()
            while v not in circle:
                circle.add(stack.pop())
            on_stack.difference_update(circle)
            if len(circle) > 1:
                circles.append(circle)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return circles


def test_no_import_circle() -> None:
    assert import_circles() == KNOWN_CIRCLES


def test_a_planted_import_circle_is_found(tmp_path: Path) -> None:
    root = tmp_path / "domain_pipe"
    (root / "core").mkdir(parents=True)
    for name in ("__init__.py", "core/__init__.py"):
        (root / name).write_text("")
    (root / "core" / "a.py").write_text("from domain_pipe.core import b\n")
    (root / "core" / "b.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import X\n"
    )
    assert import_circles(root) == [{"domain_pipe.core.a", "domain_pipe.core.b"}]
