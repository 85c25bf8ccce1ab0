"""Exceptions that the CLI maps to exit codes (2: the user's input, 1: a stage failed)."""

from __future__ import annotations


class UserError(Exception):
    """Bad input from the user: a malformed dataset, an unknown env, a wrong option (exit 2)."""


class StageError(Exception):
    """A stage ran and failed for a reason that is not the user's input (exit 1)."""
