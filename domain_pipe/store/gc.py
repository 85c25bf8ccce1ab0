"""Garbage collection: what no target reaches, and removing it, never a user's work.

Kept: every artifact whose key some target of stages.yaml plans to under some profile, and
the scratch areas of those keys (their runs may resume). A user run (a key with a "run" or
"start" event recorded with ``user`` true) is kept too, artifact and scratch, unless gc is
asked to include runs (and then only those whose latest user event is old enough). And what
any kept artifact was made from, transitively (its manifest's inputs: a robustness grid keeps
the policy it read, a sweep table its cells and their models and data), as DVC keeps a
pipeline's closure. A scratch area is never removed while its key's lock is held or within
``SCRATCH_GRACE_S`` of its last modification, whatever was asked. Removed: the rest of the
artifacts and scratch areas, and temp dirs of dead processes.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from .lock import KeyLock, LockTimeout
from .plan import HostChoice, Planner
from .store import ArtifactRef, Store

SCRATCH_GRACE_S = 3600.0  # a scratch area modified this recently (s) may belong to a live run


@dataclass(frozen=True)
class GarbageItem:
    """One thing gc would remove.

    Attributes:
        kind: "artifact" | "scratch" | "temp".
        label: "<stage>/<key>" for an artifact, else the path.
        path: the directory.
        bytes: total size of the files under it.
        age_s: seconds since its last modification or user event, whichever is later.
        ref: the artifact (None for scratch and temp dirs).
    """

    kind: str
    label: str
    path: Path
    bytes: int
    age_s: float
    ref: ArtifactRef | None = None


class Garbage(list[GarbageItem]):
    """What gc would remove: artifacts, then temp dirs, then scratch areas."""

    @property
    def bytes(self) -> int:
        return sum(item.bytes for item in self)


def reachable_keys(planner: Planner) -> set[str]:
    """Keys of every node of every target under every profile (what gc keeps), and where the
    host chose a param left at ``auto``, the keys of each other value it may choose on
    another host or device (a store built with ``--device cuda``, or copied from a machine
    with other hardware, is as reachable)."""
    targets = list(planner.spec.targets)
    keys = set()
    for profile in planner.spec.profiles:
        plan = planner.plan_targets(targets, profile)
        keys.update(p.key for p in plan)
        others = {
            (name, option)
            for p in plan
            for name, choice in p.chosen.items()
            for option in choice.options
            if option != choice.value
        }
        for name, option in sorted(others, key=repr):
            forced = Planner(
                planner.spec, planner.project, planner.stages, _forcing(planner, name, option)
            )
            keys.update(p.key for p in forced.plan_targets(targets, profile))
    return keys


def _forcing(planner: Planner, name: str, option: object):
    """``planner``'s host chooser, but ``option`` for ``name``."""
    host = planner.host

    def choose(field: str) -> HostChoice | None:
        if field == name:
            return HostChoice(option, "another host's choice")
        return host(field) if host is not None else None

    return choose


def with_upstream(artifacts: list[ArtifactRef], roots: set[str]) -> set[str]:
    """``roots`` and the key of every artifact they were made from, transitively (the inputs
    recorded in each manifest of ``artifacts``; a key without an artifact ends the walk)."""
    by_key = {ref.key: ref for ref in artifacts}
    kept: set[str] = set()
    todo = list(roots)
    while todo:
        key = todo.pop()
        if key in kept:
            continue
        kept.add(key)
        if (ref := by_key.get(key)) is not None:
            todo.extend(source["key"] for source in ref.manifest.get("inputs", {}).values())
    return kept


def tree_stats(path: Path) -> tuple[int, float]:
    """(total bytes of the files, newest mtime in s) of a directory tree, the dir included;
    symlinks are not followed, entries vanishing meanwhile are skipped."""
    try:
        total, newest = 0, path.lstat().st_mtime
    except FileNotFoundError:
        return 0, 0.0  # removed meanwhile (removing it again is a no-op)
    for dirpath, dirnames, filenames in os.walk(path):
        for name in dirnames + filenames:
            try:
                st = os.lstat(os.path.join(dirpath, name))
            except FileNotFoundError:
                continue
            newest = max(newest, st.st_mtime)
            total += st.st_size if name in filenames else 0
    return total, newest


def find_garbage(
    store: Store,
    keep: set[str],
    *,
    include_runs: bool = False,
    older_than_s: float | None = None,
    now: float | None = None,
) -> Garbage:
    """What gc removes from ``store`` when ``keep`` are the reachable keys (nothing is removed;
    nothing is written).

    Args:
        include_runs: user runs may go too, when not reachable and old enough.
        older_than_s: with include_runs, only user runs whose latest user event is at least
            this old (s); None: any age.
        now: the current time (unix s); the clock by default.
    """
    now = time.time() if now is None else now
    runs = store.user_runs()

    def unprotected(key: str) -> bool:  # not a user run gc must keep
        if key not in runs:
            return True
        return include_runs and (older_than_s is None or now - runs[key] >= older_than_s)

    def item(kind: str, label: str, path: Path, key: str | None, ref=None) -> GarbageItem:
        size, mtime = tree_stats(path)
        latest = max(mtime, runs.get(key, 0.0)) if key else mtime
        return GarbageItem(kind, label, path, size, max(0.0, now - latest), ref)

    artifacts = list(store.artifacts())
    kept = with_upstream(artifacts, keep | {r.key for r in artifacts if not unprotected(r.key)})
    items = [
        item("artifact", f"{ref.stage}/{ref.key}", ref.path, ref.key, ref)
        for ref in artifacts
        if ref.key not in kept
    ]
    items += [item("temp", str(path), path, None) for path in store.stray_paths()]
    for _, key, path in store.scratch_areas():
        if key in kept or not unprotected(key) or store.is_locked(key):
            continue
        if now - tree_stats(path)[1] >= SCRATCH_GRACE_S:  # else it may be a live run's
            items.append(item("scratch", str(path), path, key))
    return Garbage(items)


def remove_garbage(store: Store, garbage: Garbage) -> None:
    """Delete what ``find_garbage`` found (artifacts through the store, so it is logged). A
    scratch area is removed under its key's lock, and only when still idle and old enough."""
    for item in garbage:
        if item.kind == "artifact":
            store.remove(item.ref)
        elif item.kind == "scratch":
            _remove_scratch(store, item.path)
        else:
            shutil.rmtree(item.path, ignore_errors=True)


def _remove_scratch(store: Store, path: Path) -> None:
    try:
        with KeyLock(store.lock_path(path.name), timeout=0):
            if path.is_dir() and time.time() - tree_stats(path)[1] >= SCRATCH_GRACE_S:
                shutil.rmtree(path, ignore_errors=True)
    except LockTimeout:
        return  # a run of this key started since: its scratch is live again
