"""The pipeline facade: a parsed stages.yaml bound to a store and a project.

The work is done by the parts it composes: spec.py (loading stages.yaml), plan.py (parameters,
keys, status), run.py (making artifacts), gc.py (what no target reaches), repair.py
(rebuilding corrupt artifacts) and render.py (mermaid). Callers use ``Pipeline`` and the names
re-exported here.
"""

from __future__ import annotations

from pathlib import Path

from .errors import CorruptArtifact, StoreReadOnly
from .gc import Garbage, GarbageItem, find_garbage, reachable_keys
from .plan import NodeStatus, PlannedNode, Planner, check_inputs, first_difference
from .plan import status as plan_status
from .project import NEUTRAL, Project
from .render import mermaid
from .repair import repair
from .run import Hooks, Outcome, Runner
from .spec import PipelineError, PipelineSpec, StageRegistry, load_pipeline
from .stage import StageSpec
from .store import ArtifactRef, Store

__all__ = [
    "CorruptArtifact",
    "Garbage",
    "GarbageItem",
    "Hooks",
    "NodeStatus",
    "Outcome",
    "Pipeline",
    "PipelineError",
    "PipelineSpec",
    "PlannedNode",
    "Project",
    "StoreReadOnly",
    "check_inputs",
    "first_difference",
    "load_pipeline",
    "open_pipeline",
]


class Pipeline:
    """A parsed stages.yaml bound to a store.

    Args:
        spec: the parsed stages.yaml.
        store: where artifacts live.
        project: package, fingerprint exclusions, keyed/recorded packages, git checkout
            (the default is neutral: nothing project-specific).
    """

    def __init__(self, spec: PipelineSpec, store: Store, project: Project = NEUTRAL):
        self.spec = spec
        self.store = store
        self.project = project
        self.stages = StageRegistry(spec)
        self.planner = Planner(spec, project, self.stages)
        self.runner = Runner(store, project, spec.path)

    # -- planning ------------------------------------------------------------------------
    def stage(self, name: str) -> StageSpec:
        """The StageSpec of a declared stage (imports its module on first use)."""
        return self.stages.get(name)

    def check_profile(self, profile: str) -> str:
        return self.planner.check_profile(profile)

    def plan(
        self,
        target: str,
        profile: str,
        overrides: dict[str, dict] | None = None,
        seed: int | None = None,
    ) -> list[PlannedNode]:
        """See Planner.plan: every node a target needs, upstream first, with keys."""
        return self.planner.plan(target, profile, overrides, seed)

    def plan_stage(
        self,
        stage_name: str,
        profile: str,
        values: dict,
        inputs: dict[str, ArtifactRef | PlannedNode] | None = None,
    ) -> PlannedNode:
        """See Planner.plan_stage: one stage run outside the graph (a stage command)."""
        return self.planner.plan_stage(stage_name, profile, values, inputs)

    # -- status --------------------------------------------------------------------------
    def status(self, plan: list[PlannedNode], profile: str) -> list[NodeStatus]:
        """cached / stale / missing for each planned node, with the first differing field."""
        return plan_status(self.store, plan, profile)

    # -- running -------------------------------------------------------------------------
    def run(
        self,
        plan: list[PlannedNode],
        profile: str,
        device: str = "cpu",
        hooks: Hooks | None = None,
        lock_timeout: float = 3600.0,
        given: list[ArtifactRef] | None = None,
        user: bool = False,
    ) -> list[Outcome]:
        """See Runner.run: every node of the plan, upstream first, reusing cached artifacts
        (``user``: a user asked for it; gc keeps it)."""
        return self.runner.run(plan, profile, device, hooks, lock_timeout, given, user)

    def execute(
        self,
        planned: PlannedNode,
        inputs: dict[str, ArtifactRef],
        profile: str,
        device: str = "cpu",
        hooks: Hooks | None = None,
        lock_timeout: float = 3600.0,
        user: bool = False,
    ) -> Outcome:
        """Make one node from finished inputs (the cache is checked first)."""
        return self.runner.execute(planned, inputs, profile, device, hooks, lock_timeout, user)

    # -- graph-wide ----------------------------------------------------------------------
    def reachable_keys(self) -> set[str]:
        """Keys of every node of every target under every profile (what gc keeps)."""
        return reachable_keys(self.planner)

    def garbage(self, include_runs: bool = False, older_than_s: float | None = None) -> Garbage:
        """What gc would remove from the store (nothing is removed here).

        Args:
            include_runs: user runs no target reaches may go too...
            older_than_s: ...when their latest user event is at least this old (None: any).
        """
        return find_garbage(
            self.store,
            self.reachable_keys(),
            include_runs=include_runs,
            older_than_s=older_than_s,
        )

    def repair(
        self,
        device: str = "cpu",
        hooks: Hooks | None = None,
        corrupt: list[ArtifactRef] | None = None,
    ) -> list[Outcome]:
        """Quarantine every corrupt artifact (``corrupt``, else a full re-hash finds them) and
        rebuild each under its own key, upstream first; see repair.py. Returns the rebuilds'
        outcomes."""
        return repair(self.store, self.planner, self.runner, device, hooks, corrupt)

    def mermaid(self, plan: list[PlannedNode], statuses: list[NodeStatus] | None = None) -> str:
        """The plan as a mermaid flowchart (upstream on top)."""
        return mermaid(plan, statuses)


def open_pipeline(stages_file: Path, store_root: Path, project: Project = NEUTRAL) -> Pipeline:
    """Load ``stages_file`` and bind it to the store at ``store_root``, both for ``project``."""
    return Pipeline(load_pipeline(stages_file), project.open_store(store_root), project)
