"""The project's exceptions. All derive from :class:`CommandError`, which carries the exit code
(2: the user's input, 1: a stage failed); the CLI maps any of them to one line and that code."""

from __future__ import annotations

from domain_pipe.store.errors import CommandError, RunError, UsageError

__all__ = ["CommandError", "StageError", "UserError"]


class UserError(UsageError):
    """Bad input from the user: a malformed dataset, an unknown env, a wrong option (exit 2)."""


class StageError(RunError):
    """A stage ran and failed for a reason that is not the user's input (exit 1)."""
