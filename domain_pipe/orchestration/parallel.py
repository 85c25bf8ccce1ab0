"""``repro TARGET --jobs N`` / ``--executor ray``: a plan's nodes made N at a time, each as soon
as its inputs are built, as ``make -j`` and Snakemake's ``--cores`` do.

The plan is fixed before anything runs (every key known). The driver walks it in plan order:
a node whose inputs are all built is ready; a cached one is taken here (the runner's cache
check, no process), a missing one goes to the pool as a ``CellJob`` (the sweep's unit: the
ordinary runner in a worker, so its per-key lock, atomic publish and resume are those of a
sequential build). The pool is a ``LocalPool`` (worker processes here) or a ``RayPool`` (Ray
tasks on a cluster): both submit / poll / stop, so the walk is one. At most ``jobs`` nodes
build at once, each with ``threads`` torch threads. A failed node stops its dependants (they
are skipped, and named) and not the others, which go on (Snakemake's ``--keep-going``); Ctrl-C
stops every worker (the pool's ``stop``), and a rerun resumes each node from its checkpoints.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from domain_pipe.core.errors import StageError, UserError
from domain_pipe.orchestration.executors import CellJob, CellResult, Event, LocalPool, RayPool
from domain_pipe.store.pipeline import Hooks, Outcome, Pipeline, PlannedNode
from domain_pipe.store.run import stack_mates

Pool = Callable[[int], "LocalPool | RayPool"]  # jobs -> a pool (a test's may run in-process)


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

    A node that fails stops the nodes that need it (directly or not: they are skipped); every
    other node is still made, so a rerun has only the failed branch left.

    Args:
        jobs: nodes built at once (worker processes, or Ray tasks out at once).
        threads: torch threads of each worker.
        stack: nodes that may be stacked (``stack_mates``) are one job, as in ``Runner.run``.
        pool: makes the pool of ``jobs`` workers (``LocalPool``; ``RayPool`` on a cluster).

    Raises:
        UserError: every failed node failed on bad input; the failed and skipped nodes named.
        StageError: a node failed otherwise; the failed and skipped nodes named.
        KeyboardInterrupt: after the workers are stopped.
    """
    hooks = hooks or Hooks()
    pipeline.runner.check_writable(plan)
    build = _Build(pipeline, plan, profile, device, hooks, user)
    with pool(jobs) as workers:
        while build.waiting or build.running:
            for job in build.ready(jobs - len(build.running), stack):
                workers.submit(build.start(job, threads))
            if not build.running:
                continue  # only cached or skipped nodes were ready: look again
            for item in workers.poll():
                build.take(item)
    if build.failures:
        raise _failed(build.failures, build.skipped)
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
        self.skipped: list[str] = []  # nodes not made: an input failed or was skipped
        self._indexes = itertools.count()

    def ready(self, free: int, stack: bool) -> Iterator[list[PlannedNode]]:
        """Take from ``waiting`` the jobs whose inputs are built (a job: a node and, with
        ``stack``, its stack mates), at most ``free`` to build; cached ones are taken here."""
        for planned in list(self.waiting):
            if planned not in self.waiting:  # taken as an earlier node's stack mate
                continue
            if any(up in self.lost for up in planned.inputs.values()):
                self.waiting.remove(planned)  # its dependants come later in plan order
                self.skipped.append(planned.node)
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

    @property
    def lost(self) -> set[str]:
        """The nodes that will not be made in this build: failed, or skipped for it."""
        return {f.node for f in self.failures} | set(self.skipped)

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
            self.hooks.log(f"  {planned.node} failed ({item.error}): its dependants are skipped")
            return
        ref = self.pipeline.store.get(planned.stage.name, planned.key)
        self.refs[planned.node] = ref
        self.outcomes[id(planned)] = Outcome(planned.node, ref, item.cached)
        self.hooks.on_done(self.outcomes[id(planned)])


SKIPPED_NAMED = 10  # the skipped nodes an error names, then how many more


def _failed(failures: list[Failure], skipped: list[str]) -> Exception:
    """The error of a build with failed nodes, naming them and the nodes skipped for them: bad
    input (exit 2) when every failure was, else a stage failure (exit 1)."""
    bad_input = all(f.error.startswith("UserError: ") for f in failures)
    lines = [f"{f.node} ({f.key}): {f.error.replace('UserError: ', '', 1)}" for f in failures]
    if bad_input and len(lines) == 1:
        message = lines[0]
    else:
        message = f"{len(failures)} node(s) failed: " + "; ".join(lines)
    if skipped:
        names = ", ".join(skipped[:SKIPPED_NAMED])
        more = f" and {len(skipped) - SKIPPED_NAMED} more" if len(skipped) > SKIPPED_NAMED else ""
        message += f"; {len(skipped)} node(s) skipped, as they need a failed one: {names}{more}"
    return UserError(message) if bad_input else StageError(message)
