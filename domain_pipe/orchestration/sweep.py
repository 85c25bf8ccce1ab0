"""A grid of cells, planned in full, run on an executor, then collected into a table.

Three sources of cells, one shape of plan (``SweepPlan``):

- a train-policy grid from the command line (``plan_grid``): datasets × algo × λ × H × seeds,
  each cell planned exactly as the equivalent ``train-policy`` command (same key), collected
  by ``sweep-table``;
- cells of one stage over finished artifacts (``plan_given``): ``robustness --policy KEY``'s
  eval-robustness cells, collected by ``robustness``;
- a named grid of stages.yaml (``plan_target``): a target whose collector node (``sweep-table``
  or ``robustness``) takes the cells as inputs (``table5``, ``table44``, ``fig8``).

``run_sweep`` builds the cells' upstream (datasets, models, policies) in the driver, hands the
cells to an executor (``executors.py``), and, when every cell succeeded, builds the collector.
No Typer and no printing here; what happens is reported through ``SweepHooks``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from contextlib import closing
from dataclasses import dataclass, field, replace

from domain_pipe.core.errors import UserError
from domain_pipe.orchestration import workflows
from domain_pipe.orchestration.executors import CellJob, CellResult, Event
from domain_pipe.orchestration.workflows import Given
from domain_pipe.store.pipeline import Hooks, Outcome, Pipeline, PlannedNode
from domain_pipe.store.run import stack_group
from domain_pipe.store.store import ArtifactRef

CELL_STAGE = "train-policy"  # the cells of plan_grid
TABLE_STAGE = "sweep-table"  # their collector
COLLECTORS = ("sweep-table", "robustness", "toy-ablation")  # a named grid's collector stage


@dataclass(frozen=True)
class Grid:
    """A grid from the command line; None in a list means "the default" (paper §5.1 per
    dataset for λ and H, domain for the algo)."""

    datasets: tuple[str, ...]  # --dataset values (names, paths, 'toy')
    algos: tuple[str | None, ...] = (None,)
    lambdas: tuple[float | None, ...] = (None,)
    rollout_lengths: tuple[int | None, ...] = (None,)
    seeds: tuple[int, ...] = (0,)
    env: str | None = None  # --env, for local datasets whose env their name does not tell
    # other params of every cell: param path -> (the option that set it, value)
    options: dict = field(default_factory=dict)
    # any other swept params (--grid FIELD=V1,V2): (param path, its values), in order
    fields: tuple[tuple[str, tuple], ...] = ()
    shared_model: bool = False  # one model for every seed (--shared-model), else one per seed


@dataclass
class Cell:
    """One cell: its planned node and the upstream chain it reads (an index into chains)."""

    label: str
    planned: PlannedNode
    chain: int


@dataclass
class SweepPlan:
    """Everything a sweep builds, keys fixed before anything runs.

    Attributes:
        chains: upstream plans (dataset, model, ...), each runnable on its own, built first.
        cells: the cells (train-policy, eval-robustness, ...), built by the executor.
        table: the collector over the cells; ``table_inputs`` names each cell's input,
            ``table_upstream`` its other inputs (chain nodes).
    """

    chains: list[list[PlannedNode]]
    cells: list[Cell]
    table: PlannedNode
    table_inputs: dict[str, int]  # table input name -> cell index
    given: list[ArtifactRef] = field(default_factory=list)  # finished inputs, named by key
    table_upstream: dict[str, str] = field(default_factory=dict)  # other inputs -> chain node


@dataclass
class SweepHooks:
    """What the driver reports while a sweep runs."""

    upstream: Hooks = field(default_factory=Hooks)  # the upstream chains' runner hooks
    on_event: Callable[[Event], None] = lambda event: None  # a cell started / progressed
    on_result: Callable[[CellResult], None] = lambda result: None  # a cell finished


@dataclass
class SweepOutcome:
    results: list[CellResult]  # one per cell, in cell order
    table: Outcome | None  # None when some cell failed

    @property
    def failed(self) -> list[CellResult]:
        return [r for r in self.results if not r.ok]


def plan_grid(pipeline: Pipeline, grid: Grid, profile: str) -> SweepPlan:
    """Plan every cell of ``grid`` as its train-policy command would, each dataset's upstream
    (dataset, model) once.

    Raises:
        UserError: a bad value in any cell, named by its option (before anything runs).
    """
    chains: list[list[PlannedNode]] = []
    cells: list[Cell] = []
    swept = [path for path, _ in grid.fields]
    combos = list(
        itertools.product(
            grid.algos,
            grid.lambdas,
            grid.rollout_lengths,
            grid.seeds,
            *(values for _, values in grid.fields),
        )
    )
    for spec in grid.datasets:
        givens = [cell_given(grid, combo) for combo in combos]
        for given in givens:
            with given.named():  # each value reported as the option that gave it
                workflows.check_values(pipeline, CELL_STAGE, profile, [given.values])
        with givens[0].named():  # what only the full plan checks (values derived from data)
            plan = workflows.plan_many_on_model(
                pipeline,
                CELL_STAGE,
                spec,
                profile,
                [g.values for g in givens],
                env=grid.env,
                model_per_seed=not grid.shared_model,
            )
        chains.append(plan[: -len(combos)])  # this dataset's upstream, planned once
        cells += [
            Cell(cell_label(spec, p, swept), p, len(chains) - 1) for p in plan[-len(combos) :]
        ]
    _refuse_repeats(cells)
    table_inputs = {f"cell_{i:04d}": i for i in range(len(cells))}
    table = pipeline.plan_stage(
        TABLE_STAGE, profile, {}, {name: cells[i].planned for name, i in table_inputs.items()}
    )
    return SweepPlan(chains, cells, table, table_inputs)


def plan_given(
    pipeline: Pipeline,
    profile: str,
    stage: str,
    cells: list[tuple[str, dict]],
    inputs: dict[str, ArtifactRef],
    collector: str,
) -> SweepPlan:
    """Cells of ``stage`` (label, values) over finished ``inputs``, collected by ``collector``."""
    planned = [
        Cell(label, pipeline.plan_stage(stage, profile, values, inputs), 0)
        for label, values in cells
    ]
    _refuse_repeats(planned)
    table_inputs = {f"cell_{i:04d}": i for i in range(len(planned))}
    table = pipeline.plan_stage(
        collector, profile, {}, {name: planned[i].planned for name, i in table_inputs.items()}
    )
    return SweepPlan([[]], planned, table, table_inputs, list(inputs.values()))


def plan_target(
    pipeline: Pipeline, target: str, profile: str, overrides: dict | None = None
) -> SweepPlan:
    """A named grid: the nodes its collector node takes are the cells (but those other cells
    read, like toy-ablation's dataset and model), everything else the (one) upstream chain;
    cells with the same key are built once.

    Raises:
        UserError: the target has no collector node (COLLECTORS), or several.
    """
    plan = pipeline.plan(target, profile, overrides)
    tables = [p for p in plan if p.stage.name in COLLECTORS]
    if len(tables) != 1:
        raise UserError(
            f"{target} is not a named grid: it needs one {' or '.join(COLLECTORS)} node"
        )
    table = tables[0]
    index = {p.node: i for i, p in enumerate(plan)}
    taken = [plan[index[node]] for node in table.inputs.values()]
    upstream = {up for p in taken for up in p.inputs.values()}  # e.g. the cells' dataset
    cell_nodes = [p for p in taken if p.node not in upstream]
    in_cells = {p.node for p in cell_nodes}
    chain = [p for p in plan if p.node not in in_cells and p is not table]
    beyond = [p.node for p in chain if in_cells & set(p.inputs.values())]
    if beyond:  # e.g. toy: its figures read the runs its toy-omega node collects
        raise UserError(
            f"{target} is not a named grid: {', '.join(beyond)} read(s) its cells; build it "
            f"with `domain-pipe repro {target}`"
        )
    cells: list[Cell] = []
    position: dict[str, int] = {}  # cell node -> index of the cell with its key (built once)
    by_key: dict[str, int] = {}
    for p in cell_nodes:
        if p.key not in by_key:
            by_key[p.key] = len(cells)
            cells.append(Cell(p.node, p, 0))
        position[p.node] = by_key[p.key]
    table_inputs = {n: position[node] for n, node in table.inputs.items() if node in in_cells}
    from_chain = {n: node for n, node in table.inputs.items() if node not in in_cells}
    return SweepPlan([chain], cells, table, table_inputs, table_upstream=from_chain)


def cell_given(grid: Grid, combo: tuple) -> Given:
    """One cell's options: the grid's fixed ones, then its algo, λ, H, seed and --grid values
    (an option given twice for one field, e.g. --lambda and --grid method.cql_lambda, is
    refused)."""
    algo, lam, length, seed, *swept = combo
    options = {
        "method.algo": ("--algo", algo),
        "method.cql_lambda": ("--lambda", lam),
        "method.rollout_length": ("--rollout-length", length),
        "seed": ("--seeds", seed),
    }
    for (path, _), value in zip(grid.fields, swept, strict=True):
        taken = options.get(path) or grid.options.get(path)
        if taken is not None and taken[1] is not None:
            raise UserError(f"--grid {path} and {taken[0]} both set {path}: give one of them")
        options[path] = (f"--grid {path}", value)
    return Given({**grid.options, **options})


def cell_label(spec: str, planned: PlannedNode, swept: list[str] | tuple[str, ...] = ()) -> str:
    """``hopper-medium-replay-v2 domain λ=0.5 H=5 s0`` (then ``omega_at=state`` for each
    --grid field): what a person reads in the table."""
    method = planned.params.method
    label = (
        f"{spec} {method.algo} λ={method.cql_lambda:g} H={method.rollout_length} "
        f"s{planned.params.seed}"
    )
    swept_values = [
        f"{path.rsplit('.', 1)[-1]}={_value_at(planned.params, path)}" for path in swept
    ]
    return " ".join([label, *swept_values])


def _value_at(params: object, path: str) -> object:
    for name in path.split("."):
        params = getattr(params, name)
    return params


def _refuse_repeats(cells: list[Cell]) -> None:
    seen: dict[str, str] = {}
    for cell in cells:
        if cell.planned.key in seen:
            raise UserError(
                f"cells {seen[cell.planned.key]!r} and {cell.label!r} are the same run "
                f"(key {cell.planned.key}); drop the repeated value"
            )
        seen[cell.planned.key] = cell.label


def run_sweep(
    pipeline: Pipeline,
    sweep: SweepPlan,
    profile: str,
    device: str,
    executor: Callable[[list[CellJob]], Iterator[Event | CellResult]],
    threads: int,
    hooks: SweepHooks | None = None,
    stack: bool = False,
    user: str | None = None,
) -> SweepOutcome:
    """Build the upstream chains here, the cells on ``executor``, then the table (only when
    every cell succeeded). A failed cell is reported and the others go on.

    Args:
        stack: cells that differ only in their seed (``StageSpec.stack_param``) and read the
            same inputs run as one job, trained as one stack (``stack_jobs``).
        user: the user's command that runs the sweep (``Runner.run``): the upstream, every
            cell and the table are that command's runs, which gc keeps.
    """
    hooks = hooks or SweepHooks()
    given = {ref.key: ref for ref in sweep.given}  # inputs named by key
    chain_refs: list[dict[str, ArtifactRef]] = []
    for chain in sweep.chains:
        outcomes = pipeline.run(chain, profile, device, hooks.upstream, user=user)
        chain_refs.append({**given, **{o.node: o.ref for o in outcomes}})
    jobs = []
    for i, cell in enumerate(sweep.cells):
        refs = chain_refs[cell.chain]
        inputs = {inp: (refs[n].stage, refs[n].key) for inp, n in cell.planned.inputs.items()}
        where = (pipeline.spec.path, pipeline.store.root, pipeline.project)
        jobs.append(CellJob(i, cell.planned, inputs, *where, profile, device, threads, user=user))
    if stack:
        jobs = stack_jobs(jobs)
    results: list[CellResult | None] = [None] * len(sweep.cells)
    with closing(executor(jobs)) as made:  # an interrupt here stops the executor's cells too
        for item in made:
            if isinstance(item, CellResult):
                results[item.index] = item
                hooks.on_result(item)
            else:
                hooks.on_event(item)
    done = [r for r in results if r is not None]
    if len(done) != len(results) or any(not r.ok for r in done):
        return SweepOutcome(done, None)
    inputs = {name: chain_refs[0][node] for name, node in sweep.table_upstream.items()}
    for name, i in sweep.table_inputs.items():
        cell = sweep.cells[i].planned
        inputs[name] = pipeline.store.get(cell.stage.name, cell.key)
    table = pipeline.execute(sweep.table, inputs, profile, device, hooks.upstream, user=user)
    return SweepOutcome(done, table)


def stack_jobs(jobs: list[CellJob]) -> list[CellJob]:
    """Jobs merged where their cells may be made together: the same stage (one with a
    ``stack_param``), the same input artifacts, params equal but the stack param. A merged
    job is its first cell's, the others its ``mates``, in sweep order."""
    position: dict[str, int] = {}  # a group's description -> its job's place in merged
    merged: list[CellJob] = []
    for job in jobs:
        stacks_with = stack_group(job.planned)
        if stacks_with is None:
            merged.append(job)
            continue
        group = repr((stacks_with, sorted(job.inputs.items())))
        if group in position:
            first = merged[position[group]]
            merged[position[group]] = replace(first, mates=(*first.mates, (job.index, job.planned)))
        else:
            position[group] = len(merged)
            merged.append(job)
    return merged
