"""Range checks for parameter dataclasses, and the one-line error of a malformed dataset file.

A params dataclass calls these from ``__post_init__``; they raise :class:`ParamError` naming the
field, which the planner turns into a usage error (exit 2) before any stage runs, and a command
turns into its option's name (``--steps: must be > 0, got 0``). The dataclasses are thus the one
source of the valid ranges, for graph nodes, ``--set`` and command options alike.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from domain_pipe.core.errors import UserError
from domain_pipe.store.stage import ParamError


def require_positive(params: Any, *names: str) -> None:
    """Each named field is > 0 (a ``None`` value passes: it means "not set")."""
    for name in names:
        value = getattr(params, name)
        if value is not None and not value > 0:
            raise ParamError(name, f"must be > 0, got {value!r}")


def require_nonnegative(params: Any, *names: str) -> None:
    """Each named field is >= 0."""
    for name in names:
        value = getattr(params, name)
        if not value >= 0:
            raise ParamError(name, f"must be >= 0, got {value!r}")


def require_fraction(params: Any, name: str, *, low_open: bool = True, high_open: bool = True):
    """``params.<name>`` lies in (0, 1), with ``low_open``/``high_open`` False closing an end."""
    value = getattr(params, name)
    low_ok = value > 0 if low_open else value >= 0
    high_ok = value < 1 if high_open else value <= 1
    if not (low_ok and high_ok):
        interval = f"{'(' if low_open else '['}0, 1{')' if high_open else ']'}"
        raise ParamError(name, f"must be in {interval}, got {value!r}")


def require_all_positive(params: Any, name: str) -> None:
    """Every item of a tuple field (layer widths) is > 0, and there is at least one."""
    values = getattr(params, name)
    if not values or any(not v > 0 for v in values):
        raise ParamError(name, f"must be one or more values > 0, got {list(values)!r}")


def require_choice(params: Any, name: str, choices: tuple[str, ...]) -> None:
    """``params.<name>`` is one of ``choices``."""
    value = getattr(params, name)
    if value not in choices:
        raise ParamError(name, f"must be one of {', '.join(choices)}, got {value!r}")


def dataset_error(kind: str, path: Path, key: str | None, problem: str) -> UserError:
    """One-line error naming the dataset kind (``D4RL``, ``Minari``), file, key and problem."""
    where = f"{path}: key '{key}'" if key else f"{path}"
    return UserError(f"{kind} dataset {where}: {problem}".replace("\n", " "))
