"""What the store needs to know of the project that uses it, passed in by the caller.

The store itself names no project: its package, which third-party versions enter the keys,
where its git checkout is and what to tell a user all come from a ``Project``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .store import Store, env_hang_hook


@dataclass(frozen=True)
class Project:
    """The project a pipeline builds; the defaults are neutral (nothing project-specific).

    Attributes:
        package: top-level package whose modules are fingerprinted; None: the top-level
            package of each stage's module.
        exclude: dotted module prefixes left out of code fingerprints (pipeline plumbing).
        keyed_packages: distributions whose major version enters every artifact key.
        recorded_packages: distributions whose full version each manifest records.
        repo_root: the git checkout whose commit and dirty state manifests record; None
            records neither (both None).
        command: the command-line name, prefixing the store's test-hook messages.
        verify_hint: what a user is told to do when an input artifact is corrupt.
        hang_env: test hook: an environment variable naming a point where a build blocks
            (so a test can kill it there); None disables the hook.
        runtime: returns the process's compute settings for each manifest's provenance
            (e.g. thread counts); None records none.
        host: for a device (``auto``, ``cpu``, ``cuda``), the chooser of the params a plan
            leaves at ``auto`` (``plan.HostChooser``); a ``Pipeline`` given none uses
            ``host("auto")``. None: no choice (``auto`` stays, and the params' checks judge it).
    """

    package: str | None = None
    exclude: tuple[str, ...] = ()
    keyed_packages: tuple[str, ...] = ()
    recorded_packages: tuple[str, ...] = ()
    repo_root: Path | None = None
    command: str = "pipeline"
    verify_hint: str = "verify the store"
    hang_env: str | None = None
    runtime: Callable[[], dict] | None = None
    host: Callable[[str], Callable] | None = None

    def package_of(self, module: str) -> str:
        """The package fingerprinted for a stage implemented in ``module``."""
        return self.package or module.split(".")[0]

    def open_store(self, root: Path) -> Store:
        """A Store at ``root`` with this project's messages and test hook."""
        hang = env_hang_hook(self.hang_env, self.command) if self.hang_env else None
        return Store(root, verify_hint=self.verify_hint, hang=hang)


NEUTRAL = Project()  # the default: no project-specific package, versions, checkout or messages
