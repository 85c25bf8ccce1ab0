"""Repair: quarantine corrupt artifacts and rebuild each under its own key.

Each corrupt artifact is re-planned from its manifest (``Planner.replan``), which refuses when
today's code would give another key. Everything is planned and checked before anything moves;
then every corrupt artifact is quarantined (``.corrupt/``) and rebuilt, upstream first, from
inputs found in the store by key.
"""

from __future__ import annotations

from .plan import PlannedNode, Planner
from .run import Hooks, Outcome, Runner
from .spec import PipelineError
from .store import ArtifactRef, Store


def repair_order(corrupt: list[ArtifactRef]) -> list[ArtifactRef]:
    """The corrupt artifacts, each after the corrupt artifacts it takes as inputs."""
    by_key = {ref.key: ref for ref in corrupt}
    seen: set[str] = set()
    order: list[ArtifactRef] = []

    def visit(ref: ArtifactRef) -> None:
        if ref.key in seen:
            return
        seen.add(ref.key)
        for source in ref.manifest.get("inputs", {}).values():
            if source.get("key") in by_key:
                visit(by_key[source["key"]])
        order.append(ref)

    for ref in corrupt:
        visit(ref)
    return order


def _check_sources(store: Store, order: list[ArtifactRef]) -> None:
    """Every input of every artifact to rebuild is in the store, or rebuilt before it."""
    rebuilt = {ref.key for ref in order}
    for ref in order:
        for name, source in ref.manifest.get("inputs", {}).items():
            if source["key"] not in rebuilt and store.get(source["stage"], source["key"]) is None:
                raise PipelineError(
                    f"cannot rebuild {ref.stage}/{ref.key}: its input {name!r} "
                    f"({source['stage']}/{source['key']}) is not in the store; "
                    "rebuild it with repro"
                )


def repair(
    store: Store,
    planner: Planner,
    runner: Runner,
    device: str = "cpu",
    hooks: Hooks | None = None,
    corrupt: list[ArtifactRef] | None = None,
) -> list[Outcome]:
    """Find corrupt artifacts (every file re-hashed), quarantine them and rebuild them.

    Args:
        corrupt: the corrupt artifacts when the caller has just found them (skips the re-hash).

    Returns:
        the outcomes of the rebuilds, upstream first (empty when nothing is corrupt).
    Raises:
        PipelineError: some artifact cannot be rebuilt to its key, or lacks an input
            (nothing was moved).
        StoreReadOnly: something is corrupt and the store is not writable.
    """
    if corrupt is None:
        corrupt = [ref for ref, _ in store.corrupt(full=True)]
    order = repair_order(corrupt)
    if not order:
        return []
    store.require_writable(f"{len(order)} corrupt artifact(s) would be rebuilt")
    plans: dict[str, PlannedNode] = {ref.key: planner.replan(ref.manifest) for ref in order}
    _check_sources(store, order)
    for ref in order:
        store.quarantine(ref)
    done: dict[str, ArtifactRef] = {}
    outcomes = []
    for ref in order:
        inputs = {
            name: done.get(source["key"]) or store.get(source["stage"], source["key"])
            for name, source in ref.manifest.get("inputs", {}).items()
        }
        profile = ref.manifest.get("profile", "")
        outcome = runner.execute(plans[ref.key], inputs, profile, device, hooks)
        done[ref.key] = outcome.ref
        outcomes.append(outcome)
    return outcomes
