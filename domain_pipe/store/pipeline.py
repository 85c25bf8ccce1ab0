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
from .plan import (
    HostChoice,
    HostChooser,
    NodeStatus,
    PlannedNode,
    Planner,
    check_inputs,
    first_difference,
)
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
    "HostChoice",
    "HostChooser",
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
        host: chooses the value of params left at ``auto`` when planning (``plan.py``)
            [default: the project's, for device ``auto``; none without one].
    """

    def __init__(
        self,
        spec: PipelineSpec,
        store: Store,
        project: Project = NEUTRAL,
        host: HostChooser | None = None,
    ):
        self.spec = spec
        self.store = store
        self.project = project
        self.stages = StageRegistry(spec)
        if host is None and project.host is not None:
            host = project.host("auto")
        self.planner = Planner(spec, project, self.stages, host)
        self.runner = Runner(store, project, spec.path)
        # planning and running are the planner's and the runner's own methods, not wrappers
        self.check_profile = self.planner.check_profile
        self.plan = self.planner.plan  # every node a target needs, upstream first, with keys
        self.plan_stage = self.planner.plan_stage  # one stage run outside the graph
        self.run = self.runner.run  # a plan's nodes, upstream first, reusing cached artifacts
        self.execute = self.runner.execute  # one node from finished inputs

    def stage(self, name: str) -> StageSpec:
        """The StageSpec of a declared stage (imports its module on first use)."""
        return self.stages.get(name)

    # -- status --------------------------------------------------------------------------
    def status(self, plan: list[PlannedNode], profile: str) -> list[NodeStatus]:
        """cached / stale / missing for each planned node, with the first differing field."""
        return plan_status(self.store, plan, profile)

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


def open_pipeline(
    stages_file: Path,
    store_root: Path,
    project: Project = NEUTRAL,
    host: HostChooser | None = None,
) -> Pipeline:
    """Load ``stages_file`` and bind it to the store at ``store_root``, both for ``project``
    (``host``: the chooser of params left at ``auto``)."""
    return Pipeline(load_pipeline(stages_file), project.open_store(store_root), project, host)
