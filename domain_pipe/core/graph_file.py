"""Which ``stages.yaml`` (the pipeline graph) a command uses, and why there are two copies.

The graph lives in two places, byte for byte the same:

- ``stages.yaml`` at the repository root is the one you read and edit; README and docs point
  at it, and a source checkout (an editable install) runs from it;
- ``domain_pipe/stages.yaml`` is a copy shipped as package data. A wheel (``pip install .``,
  not editable) installs only the package into site-packages, with no repository around it,
  so without this copy an installed ``domain-pipe`` would have no graph at all.

The copy is a file, not a symlink, so that every build backend and platform ships it as is.
It must not drift from the top-level file: ``tests/test_packaging.py`` compares the two, and
``python -m domain_pipe.core.graph_file`` copies the top-level file over the shipped one
(``--check`` only reports, exit 1 when they differ).

:func:`find_graph` picks the graph a command uses, the first of:

1. the path given explicitly (the ``--graph PATH`` option);
2. ``$DOMAIN_PIPE_GRAPH``;
3. ``$DOMAIN_PIPE_STAGES`` (the older name, still honoured);
4. ``./stages.yaml`` in the current directory;
5. the copy shipped inside the package (:data:`SHIPPED`).

A path given by 1-3 that is not a file is a usage error (exit 2) naming where it came from.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

from .errors import UserError

__all__ = [
    "GRAPH_ENV",
    "LEGACY_ENV",
    "SHIPPED",
    "find_graph",
    "in_sync",
    "main",
    "source_root",
    "sync",
    "top_level_graph",
]

GRAPH_ENV = "DOMAIN_PIPE_GRAPH"
LEGACY_ENV = "DOMAIN_PIPE_STAGES"  # the variable's earlier name; read after GRAPH_ENV
LOCAL = "stages.yaml"  # looked for in the current directory
SHIPPED = Path(__file__).resolve().parent.parent / "stages.yaml"  # domain_pipe/stages.yaml
"""The graph shipped as package data (a copy of :func:`top_level_graph`)."""


def _existing(path: Path, origin: str) -> Path:
    if not path.is_file():
        what = "not a file" if path.exists() else "no such file"
        raise UserError(f"{origin}{path}: {what}")
    return path


def find_graph(explicit: Path | str | None = None) -> Path:
    """The graph a command uses: ``explicit``, else ``$DOMAIN_PIPE_GRAPH``, else
    ``$DOMAIN_PIPE_STAGES``, else ``./stages.yaml``, else :data:`SHIPPED`.

    Paths are returned as given (a relative one stays relative to the current directory).

    Raises:
        UserError: ``explicit`` or the variable's path is not a file (exit 2), or nothing
            was found (only when the package was installed without its shipped copy).
    """
    if explicit is not None:
        return _existing(Path(explicit), "--graph ")
    for var in (GRAPH_ENV, LEGACY_ENV):
        value = os.environ.get(var)
        if value:  # set but empty counts as unset
            return _existing(Path(value), f"${var}=")
    local = Path(LOCAL)
    if local.is_file():
        return local
    if SHIPPED.is_file():
        return SHIPPED
    raise UserError(
        f"no stages.yaml: pass --graph PATH, set ${GRAPH_ENV} or run where ./{LOCAL} exists "
        f"(the copy that ships with the package, {SHIPPED}, is missing: reinstall domain-pipe)"
    )


def top_level_graph() -> Path:
    """The repository's ``stages.yaml`` (the one you edit), beside the package directory.

    It exists only in a source checkout; in site-packages this path names nothing.
    """
    return Path(__file__).resolve().parents[2] / "stages.yaml"


def source_root() -> Path | None:
    """The repository root when the package runs from a source checkout, else None.

    A source checkout (an editable install, or the repo on ``PYTHONPATH``) has
    ``pyproject.toml`` and ``stages.yaml`` beside the package; an installed package sits in
    site-packages, whose git state (if a venv lives inside some checkout) says nothing about
    the installed code. Meant for ``Project.repo_root``: None records no git state.
    """
    root = top_level_graph().parent
    return root if (root / "pyproject.toml").is_file() and top_level_graph().is_file() else None


def in_sync() -> bool:
    """Whether the shipped copy is byte-identical to the top-level graph."""
    top = top_level_graph()
    return top.is_file() and SHIPPED.is_file() and top.read_bytes() == SHIPPED.read_bytes()


def sync() -> bool:
    """Copy the top-level ``stages.yaml`` over the shipped copy; True if it changed.

    Raises:
        UserError: not a source checkout (no top-level ``stages.yaml`` beside the package).
    """
    top = top_level_graph()
    if not top.is_file():
        raise UserError(f"{top}: no such file (sync works in a source checkout only)")
    if in_sync():
        return False
    shutil.copyfile(top, SHIPPED)
    return True


def main(argv: list[str] | None = None) -> int:
    """``python -m domain_pipe.core.graph_file [--check]``: run after editing the graph."""
    parser = argparse.ArgumentParser(
        prog="python -m domain_pipe.core.graph_file",
        description=f"Copy {top_level_graph()} over the shipped copy {SHIPPED}.",
    )
    parser.add_argument(
        "--check", action="store_true", help="only report; exit 1 if the two differ"
    )
    args = parser.parse_args(argv)
    try:
        if args.check:
            if in_sync():
                print(f"{SHIPPED} matches {top_level_graph()}")
                return 0
            print(
                f"{SHIPPED} differs from {top_level_graph()}: "
                "run python -m domain_pipe.core.graph_file",
                file=sys.stderr,
            )
            return 1
        changed = sync()
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return e.exit_code
    print(f"{'updated' if changed else 'already up to date:'} {SHIPPED}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
