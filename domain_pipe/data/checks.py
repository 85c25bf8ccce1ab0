"""Range checks for parameter dataclasses (a failed check is the user's input error: exit 2),
and the one-line error of a malformed dataset file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from domain_pipe.errors import UserError


def require_positive(params: Any, *names: str) -> None:
    """Raise ValueError naming the first field of ``params`` that is not > 0."""
    for name in names:
        value = getattr(params, name)
        if not value > 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")


def require_choice(params: Any, name: str, choices: tuple[str, ...]) -> None:
    """Raise ValueError when ``params.<name>`` is not one of ``choices``."""
    value = getattr(params, name)
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")


def dataset_error(kind: str, path: Path, key: str | None, problem: str) -> UserError:
    """One-line error naming the dataset kind (``D4RL``, ``Minari``), file, key and problem."""
    where = f"{path}: key '{key}'" if key else f"{path}"
    return UserError(f"{kind} dataset {where}: {problem}".replace("\n", " "))
