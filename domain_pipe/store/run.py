"""Running a plan: make each node from finished inputs, reuse cached artifacts, and write the
manifest (key material plus provenance) of what was built."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .errors import StoreReadOnly
from .plan import PlannedNode
from .project import Project
from .provenance import git_state, host_info, package_version
from .stage import RunContext
from .store import ArtifactRef, StageResult, Store


@dataclass
class Outcome:
    """The result of making one node: the artifact and whether it came from the cache."""

    node: str
    ref: ArtifactRef
    cached: bool

    def as_json(self) -> dict:
        return {
            "stage": self.ref.stage,
            "node": self.node,
            "key": self.ref.key,
            "cached": self.cached,
            "path": str(self.ref.path),
            "outputs": {
                name: str(self.ref.path / rel)
                for name, rel in self.ref.manifest.get("outputs", {}).items()
            },
            "metrics": self.ref.manifest.get("metrics", {}),
        }


@dataclass
class Hooks:
    """Callbacks from the runner to whatever shows progress (the CLI's rich console)."""

    on_start: Callable[[PlannedNode], None] = lambda planned: None
    on_done: Callable[[Outcome], None] = lambda outcome: None
    on_wait: Callable[[PlannedNode, dict], None] = lambda planned, holder: None
    progress: Callable[[str, float, float | None], None] = lambda *a: None
    log: Callable[[str], None] = lambda msg: None


def stack_group(planned: PlannedNode) -> str | None:
    """What a node shares with the nodes it may be made with: its stage and its params but the
    stage's ``stack_param`` (None: the stage does not stack). Inputs are compared apart."""
    field = planned.stage.stack_param
    if field is None:
        return None
    params = {k: v for k, v in planned.material["params"].items() if k != field}
    return repr((planned.stage.name, params))


def stack_mates(planned: PlannedNode, plan: list[PlannedNode]) -> list[PlannedNode]:
    """``planned`` and the later nodes of ``plan`` that may be made with it: the same
    ``stack_group`` and the same inputs. Returns: them in plan order, ``planned`` first (only
    ``planned`` when its stage does not stack)."""
    group = stack_group(planned)
    if group is None:
        return [planned]
    start = next(i for i, node in enumerate(plan) if node is planned) + 1
    return [planned] + [
        other
        for other in plan[start:]
        if other.inputs == planned.inputs and stack_group(other) == group
    ]


class Runner:
    """Makes planned nodes in a store.

    Args:
        store: where artifacts live.
        project: what manifests record (git checkout, package versions).
        stages_file: the stages.yaml the plans came from (recorded in each manifest).
    """

    def __init__(self, store: Store, project: Project, stages_file: Path):
        self.store = store
        self.project = project
        self.stages_file = stages_file
        self._git: dict | None = None  # the checkout's state at this runner's first build

    def run(
        self,
        plan: list[PlannedNode],
        profile: str,
        device: str = "cpu",
        hooks: Hooks | None = None,
        lock_timeout: float = 3600.0,
        given: list[ArtifactRef] | None = None,
        user: str | None = None,
        stack: bool = False,
    ) -> list[Outcome]:
        """Make every node of the plan, upstream first, reusing cached artifacts.

        Args:
            stack: make the nodes that may be stacked (``StageSpec.stack_param``: the same
                stage and inputs, params equal but that one) together, where the first of them
                comes in the plan.
            given: finished artifacts that planned nodes take as inputs (a stage command's
                ``--agent KEY``); such an input names the artifact's key instead of a node.
            user: the command a user ran for this (``train-policy``, ``sweep``, ...; None: a
                build of the graph's targets): recorded with every node's events, so gc keeps
                its artifacts and scratch unless asked, and ``show`` says which command made
                it.
        Raises:
            StoreReadOnly: some node is not in the store and the store is not writable
                (checked before anything runs).
            CorruptArtifact: a cached artifact or an input does not match its manifest.
        """
        hooks = hooks or Hooks()
        self.check_writable(plan)
        refs: dict[str, ArtifactRef] = {ref.key: ref for ref in given or []}
        done: dict[int, Outcome] = {}  # id of a planned node -> its outcome
        for planned in plan:
            if id(planned) in done:  # made with an earlier node's stack
                continue
            inputs = {inp: refs[up] for inp, up in planned.inputs.items()}
            mates = stack_mates(planned, plan) if stack else [planned]
            if len(mates) == 1:
                group = [self.execute(planned, inputs, profile, device, hooks, lock_timeout, user)]
            else:
                group = self.execute_stacked(
                    mates, inputs, profile, device, hooks, lock_timeout, user
                )
            for mate, outcome in zip(mates, group, strict=True):
                refs[mate.node] = outcome.ref
                done[id(mate)] = outcome
        return [done[id(planned)] for planned in plan]

    def check_writable(self, plan: list[PlannedNode]) -> None:
        """Raise StoreReadOnly when some planned node is not in the store and the store is
        not writable (so a read-only store fails before anything runs)."""
        todo = [p for p in plan if self.store.get(p.stage.name, p.key) is None]
        if todo and not self.store.writable():
            raise StoreReadOnly(
                f"store is read-only: {self.store.root} ({len(todo)} stage(s) would be built: "
                f"first {todo[0].node})"
            )

    def execute(
        self,
        planned: PlannedNode,
        inputs: dict[str, ArtifactRef],
        profile: str,
        device: str = "cpu",
        hooks: Hooks | None = None,
        lock_timeout: float = 3600.0,
        user: str | None = None,
    ) -> Outcome:
        """Make one node from finished inputs (the cache is checked first).

        Args:
            user: the user's command that asked for this run (as in ``run``).
        """
        return self.execute_stacked([planned], inputs, profile, device, hooks, lock_timeout, user)[
            0
        ]

    def execute_stacked(
        self,
        mates: list[PlannedNode],
        inputs: dict[str, ArtifactRef],
        profile: str,
        device: str = "cpu",
        hooks: Hooks | None = None,
        lock_timeout: float = 3600.0,
        user: str | None = None,
    ) -> list[Outcome]:
        """Make stack mates (``stack_mates``) in one ``run_stacked`` call (one node alone:
        ``stage.run``); the cached ones are reused and left out of it.

        Each node is built under its own key's lock, one build inside the other's builder, so
        that the stacked run starts when every key it makes is held, and a failure removes
        every unpublished output (each key's scratch, so its resume state, is kept).
        """
        hooks = hooks or Hooks()
        stage = mates[0].stage
        claimed: list[tuple[int, RunContext]] = []  # (index in mates, its context)
        results: dict[int, StageResult] = {}
        outcomes: list[Outcome] = []

        def run_claimed() -> None:
            if claimed:
                for index, _ in claimed:
                    hooks.on_start(mates[index])
                contexts = [ctx for _, ctx in claimed]
                stacked = (
                    stage.run_stacked(contexts) if len(mates) > 1 else [stage.run(contexts[0])]
                )
                results.update((i, r) for (i, _), r in zip(claimed, stacked, strict=True))

        def build_from(index: int) -> None:
            """Build mates[index:], each inside the previous one's builder."""
            if index == len(mates):
                run_claimed()
                return
            planned = mates[index]

            def builder(out_dir: Path, scratch_dir: Path) -> StageResult:
                ctx = RunContext(
                    planned.params, inputs, out_dir, scratch_dir, device, hooks.progress, hooks.log
                )
                claimed.append((index, ctx))
                build_from(index + 1)  # the next key's build runs inside this one
                return results[index]

            manifest = self.manifest(planned, inputs, profile, device)
            ref, cached = self.store.build(
                stage.name,
                planned.key,
                manifest,
                builder,
                inputs,
                lock_timeout,
                on_wait=lambda h: hooks.on_wait(planned, h),
                user=user,
            )
            if cached:  # its builder did not run: the rest are still to be made
                build_from(index + 1)
            outcomes.append(Outcome(planned.node, ref, cached))

        build_from(0)
        outcomes.reverse()  # the innermost build finished first
        for planned, outcome in zip(mates, outcomes, strict=True):
            self.store.record(
                "run",
                node=planned.node,
                profile=profile,
                stage=stage.name,
                key=planned.key,
                cached=outcome.cached,
                user=user is not None,
                command=user,
            )
            hooks.on_done(outcome)
        return outcomes

    def manifest(
        self, planned: PlannedNode, inputs: dict[str, ArtifactRef], profile: str, device: str
    ) -> dict:
        """The manifest fields of a node's artifact, before the store adds files and timing."""
        params = planned.material["params"]
        manifest = {
            "node": planned.node,
            "profile": profile,
            "material": planned.material,
            "params": params,
            "seed": params.get("seed"),
            "inputs": {n: {"stage": r.stage, "key": r.key} for n, r in inputs.items()},
            "provenance": self.provenance(device),
        }
        if planned.chosen:  # params left at auto: the value the host chose and why
            manifest["chosen"] = {name: str(c) for name, c in sorted(planned.chosen.items())}
        return manifest

    def git_state(self) -> dict:
        """The checkout's commit and dirty flag, read once: at this runner's first build, the
        code this process imported and runs. A commit made while a long build runs does not
        change what its later artifacts record (they were not built by that commit's code)."""
        if self._git is None:
            root = self.project.repo_root
            self._git = git_state(root) if root is not None else {"commit": None, "dirty": None}
        return self._git

    def provenance(self, device: str) -> dict:
        """Git state, host, device, stages file and package versions of a run."""
        return {
            **self.git_state(),
            **host_info(),
            "device": device,
            **(self.project.runtime() if self.project.runtime else {}),
            "stages_file": str(self.stages_file),
            "packages": {p: package_version(p) for p in self.project.recorded_packages},
        }
