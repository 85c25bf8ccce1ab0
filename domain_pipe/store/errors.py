"""The one root of every error a command reports: it carries the exit code the CLI returns.

It lives in the store (the bottom layer) so the store's own errors share the root without the
store importing anything of the project above it.
"""

from __future__ import annotations


class CommandError(Exception):
    """An error that ends a command with one line on stderr and ``exit_code``."""

    exit_code: int = 1


class UsageError(CommandError):
    """The caller's input is wrong (an option, a file, a graph entry): exit 2, nothing ran."""

    exit_code = 2


class RunError(CommandError):
    """Work started and failed for a reason that is not the caller's input: exit 1."""

    exit_code = 1


class StoreReadOnly(UsageError):
    """A command would build into a store it cannot write (a read-only mount): exit 2."""


class CorruptArtifact(RunError):
    """A finished artifact's files no longer match its manifest (checked on every reuse)."""
