"""Garbage collection: what no target reaches, and removing it.

Kept: every artifact whose key some target of stages.yaml plans to under some profile, and
the scratch areas of those keys (their runs may resume). Removed: other artifacts, scratch
areas of other keys that nobody is building, and temp dirs of dead processes.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from .plan import Planner
from .store import ArtifactRef, Store


@dataclass
class Garbage:
    """What gc would remove.

    Attributes:
        artifacts: finished artifacts no target reaches.
        leftovers: temp dirs of dead processes, then scratch areas of unreachable idle keys.
    """

    artifacts: list[ArtifactRef]
    leftovers: list[Path]


def reachable_keys(planner: Planner) -> set[str]:
    """Keys of every node of every target under every profile (what gc keeps)."""
    keys = set()
    for profile in planner.spec.profiles:
        for target in planner.spec.targets:
            keys.update(p.key for p in planner.plan(target, profile))
    return keys


def find_garbage(store: Store, keep: set[str]) -> Garbage:
    """What gc removes from ``store`` when ``keep`` are the reachable keys (nothing is removed)."""
    artifacts = [ref for ref in store.artifacts() if ref.key not in keep]
    scratch = [
        path
        for _, key, path in store.scratch_areas()
        if key not in keep and not store.is_locked(key)
    ]
    return Garbage(artifacts, store.stray_paths() + scratch)


def remove_garbage(store: Store, garbage: Garbage) -> None:
    """Delete what ``find_garbage`` found (artifacts through the store, so it is logged)."""
    for ref in garbage.artifacts:
        store.remove(ref)
    for path in garbage.leftovers:
        shutil.rmtree(path, ignore_errors=True)
