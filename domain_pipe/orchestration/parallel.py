"""``repro TARGET --jobs N``: a plan's nodes made N at a time, each as soon as its inputs are
built, as ``make -j`` and Snakemake's ``--cores`` do.

The plan is fixed before anything runs (every key known). The driver walks it in plan order:
a node whose inputs are all built is ready; a cached one is taken here (the runner's cache
check, no process), a missing one goes to a ``LocalPool`` worker as a ``CellJob`` (the sweep's
unit: the ordinary runner in that process, so its per-key lock, atomic publish and resume are
those of a sequential build). At most ``jobs`` nodes build at once, each with ``threads`` torch
threads. A failure lets the running nodes finish and starts nothing new (make's rule); Ctrl-C
stops every worker (``LocalPool.stop``), and a rerun resumes each node from its checkpoints.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from domain_pipe.core.errors import StageError, UserError
from domain_pipe.orchestration.executors import CellJob, CellResult, Event, LocalPool
from domain_pipe.store.pipeline import Hooks, Outcome, Pipeline, PlannedNode
from domain_pipe.store.run import stack_mates

Pool = Callable[[int], "LocalPool"]  # workers -> a pool (a test passes one that runs in-process)


@dataclass(frozen=True)
class Failure:
    """A node whose build failed, and why ("ExceptionType: message")."""

    node: str
    key: str
    error: str


def run_parallel(
    pipeline: Pipeline,
    plan: list[PlannedNode],
    profile: str,
    device: str,
    jobs: int,
    threads: int,
    hooks: Hooks | None = None,
    user: str | None = None,
    stack: bool = False,
    pool: Pool = LocalPool,
) -> list[Outcome]:
    """Make every node of ``plan``, up to ``jobs`` at a time (``Runner.run``'s result).

    Args:
        jobs: nodes built at once (worker processes).
        threads: torch threads of each worker.
        stack: nodes that may be stacked (``stack_mates``) are one job, as in ``Runner.run``.
        pool: makes the worker pool (``LocalPool``).

    Raises:
        UserError: a node failed on bad input (the first failure's line).
        StageError: a node failed otherwise; every failure is named.
        KeyboardInterrupt: after the workers are stopped.
    """
    hooks = hooks or Hooks()
    pipeline.runner.check_writable(plan)
    build = _Build(pipeline, plan, profile, device, hooks, user)
    with pool(jobs) as workers:
        while build.waiting or build.running:
            if not build.failures:
                for job in build.ready(jobs - len(build.running), stack):
                    workers.submit(build.start(job, threads))
            if not build.running:
                if build.failures:
                    break
                continue  # only cached nodes were ready: look again
            for item in workers.poll():
                build.take(item)
    if build.failures:
        raise _failed(build.failures)
    return [build.outcomes[id(planned)] for planned in plan]


class _Build:
    """The state of one parallel build: what waits, what runs, what is built."""

    def __init__(self, pipeline, plan, profile, device, hooks, user) -> None:
        self.pipeline, self.profile, self.device, self.hooks, self.user = (
            pipeline,
            profile,
            device,
            hooks,
            user,
        )
        self.waiting = list(plan)  # not started, in plan order
        self.refs: dict = {}  # node -> its artifact, once built
        self.outcomes: dict[int, Outcome] = {}  # id of a planned node -> its outcome
        self.cells: dict[int, PlannedNode] = {}  # a running node's cell index -> the node
        self.running: dict[int, set[int]] = {}  # a job's index -> its cells still running
        self.failures: list[Failure] = []
        self._indexes = itertools.count()

    def ready(self, free: int, stack: bool) -> Iterator[list[PlannedNode]]:
        """Take from ``waiting`` the jobs whose inputs are built (a job: a node and, with
        ``stack``, its stack mates), at most ``free`` to build; cached ones are taken here."""
        for planned in list(self.waiting):
            if planned not in self.waiting:  # taken as an earlier node's stack mate
                continue
            if not all(up in self.refs for up in planned.inputs.values()):
                continue
            job = stack_mates(planned, self.waiting) if stack else [planned]
            if all(self.pipeline.store.get(p.stage.name, p.key) for p in job):
                for node in job:
                    self.waiting.remove(node)
                    self._take_cached(node)
                continue
            if free <= 0:
                continue
            free -= 1
            for node in job:
                self.waiting.remove(node)
            yield job
        if not self.running and self.waiting and not self._any_ready():
            raise StageError(f"{self.waiting[0].node}: its inputs are not in the plan")

    def _any_ready(self) -> bool:
        return any(all(up in self.refs for up in p.inputs.values()) for p in self.waiting)

    def _take_cached(self, planned: PlannedNode) -> None:
        """A cached node, taken in the driver through the runner (its check, its record)."""
        inputs = {name: self.refs[up] for name, up in planned.inputs.items()}
        outcome = self.pipeline.execute(
            planned, inputs, self.profile, self.device, self.hooks, user=self.user
        )
        self.refs[planned.node] = outcome.ref
        self.outcomes[id(planned)] = outcome

    def start(self, job: list[PlannedNode], threads: int) -> CellJob:
        """Say what starts beside what; the worker's job for ``job``'s nodes (the first node,
        the rest as its stack mates)."""
        indexes = [next(self._indexes) for _ in job]
        beside = [self.cells[i].node for cells in self.running.values() for i in cells]
        self.cells.update(zip(indexes, job))
        self.running[indexes[0]] = set(indexes)
        for planned in job:
            self.hooks.on_start(planned)
        names = "+".join(p.node for p in job)
        self.hooks.log(f"  {names} runs beside: {', '.join(beside) or 'nothing else'}")
        first = job[0]
        inputs = {
            name: (self.refs[up].stage, self.refs[up].key) for name, up in first.inputs.items()
        }
        where = (self.pipeline.spec.path, self.pipeline.store.root, self.pipeline.project)
        mates = tuple(zip(indexes[1:], job[1:]))
        return CellJob(
            indexes[0], first, inputs, *where, self.profile, self.device, threads, mates, self.user
        )

    def take(self, item: Event | CellResult) -> None:
        """A worker's progress event, or a cell's result."""
        if not isinstance(item, CellResult):
            index, event, payload = item
            if event == "progress" and index in self.running:
                description, completed, total = payload  # the stage's own bar, named by node
                task = description.split(" ")[0]
                named = self.cells[index].node + description[len(task) :]
                self.hooks.progress(named, completed, total)
            return
        planned = self.cells.pop(item.index)
        job = next(first for first, cells in self.running.items() if item.index in cells)
        self.running[job].discard(item.index)
        if not self.running[job]:
            del self.running[job]
        if not item.ok:
            self.failures.append(Failure(planned.node, planned.key, item.error or ""))
            return
        ref = self.pipeline.store.get(planned.stage.name, planned.key)
        self.refs[planned.node] = ref
        self.outcomes[id(planned)] = Outcome(planned.node, ref, item.cached)
        self.hooks.on_done(self.outcomes[id(planned)])


def _failed(failures: list[Failure]) -> Exception:
    """The error of a build with failed nodes: the first one's, as bad input when it was."""
    lines = [f"{f.node} ({f.key}): {f.error}" for f in failures]
    if failures[0].error.startswith("UserError: "):
        return UserError(lines[0].replace("UserError: ", "", 1))
    return StageError(f"{len(failures)} node(s) failed: " + "; ".join(lines))
