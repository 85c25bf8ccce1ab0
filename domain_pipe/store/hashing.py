"""Canonical JSON, file digests and AST-normalised code fingerprints."""

from __future__ import annotations

import ast
import hashlib
import importlib.machinery
import importlib.util
import json
from functools import cache
from pathlib import Path
from typing import Any

KEY_LENGTH = 20  # hex characters of the sha256 kept in artifact keys (80 bits)


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: equal values give equal bytes."""
    return json.dumps(
        obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
    )


def digest_json(obj: Any) -> str:
    """sha256 of the canonical JSON of ``obj``, truncated to KEY_LENGTH hex characters."""
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:KEY_LENGTH]


def file_sha256(path: Path, chunk: int = 1 << 20) -> str:
    """Full sha256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if (
                body
                and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)
            ):
                node.body = body[1:] or [ast.Pass()]
    return tree


def normalised_source_digest(source: str) -> str:
    """Digest of the code's AST without docstrings, comments or formatting."""
    tree = _strip_docstrings(ast.parse(source))
    return hashlib.sha256(ast.dump(tree, include_attributes=False).encode()).hexdigest()[
        :KEY_LENGTH
    ]


def _module_file(name: str) -> Path | None:
    """The source file of module ``name``, found without importing anything: the finders walk
    down the packages' search paths (``find_spec("a.b.c")`` would import ``a.b``, running its
    top-level code). None for an attribute of a module, a built-in or a compiled module."""
    parts = name.split(".")
    try:
        spec = importlib.util.find_spec(parts[0])
        for i in range(1, len(parts)):
            if spec is None or spec.submodule_search_locations is None:
                return None  # ``name`` is an attribute of a module, not a submodule
            spec = importlib.machinery.PathFinder.find_spec(
                ".".join(parts[: i + 1]), spec.submodule_search_locations
            )
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    return Path(spec.origin)


def _imported_modules(tree: ast.AST, current: str, is_package: bool) -> set[str]:
    """Absolute names of the modules a module's AST imports (relative imports resolved)."""
    found: set[str] = set()
    base_parts = current.split(".") if is_package else current.split(".")[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = base_parts[: len(base_parts) - node.level + 1]
                module = ".".join(parts + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.add(module)
            found.update(f"{module}.{alias.name}" for alias in node.names)
    return found


@cache
def _module_digest_and_imports(path: Path, mtime_ns: int, name: str) -> tuple[str, frozenset[str]]:
    source = path.read_text()
    tree = ast.parse(source)
    imports = _imported_modules(tree, name, path.name == "__init__.py")
    return normalised_source_digest(source), frozenset(imports)


def code_fingerprint(
    root_module: str, package: str, exclude: tuple[str, ...] = ()
) -> dict[str, str]:
    """Digests of ``root_module`` and every module of ``package`` it imports, transitively.

    Args:
        root_module: dotted name of the module whose code a stage runs.
        package: only modules under this top-level package are followed (third-party code is
            covered by the package versions in the key instead).
        exclude: dotted prefixes never followed (e.g. the store itself, the CLI).
    Returns:
        {module name: normalised digest}, sorted by name.
    """
    seen: dict[str, str] = {}
    todo = [root_module]
    while todo:
        name = todo.pop()
        if name in seen or any(name == e or name.startswith(e + ".") for e in exclude):
            continue
        path = _module_file(name)
        if path is None:
            continue
        digest, imports = _module_digest_and_imports(path, path.stat().st_mtime_ns, name)
        seen[name] = digest
        todo.extend(m for m in imports if m == package or m.startswith(package + "."))
    seen.pop(package, None)  # the top-level __init__ carries no stage logic
    return dict(sorted(seen.items()))
