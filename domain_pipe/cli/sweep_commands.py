"""The grid commands, on local processes or a Ray cluster, with a live table of the cells:
``sweep`` (train-policy cells; a tidy table, CSV and Parquet, as its own artifact) and
``robustness`` (eval-robustness cells of one policy; Fig. 8's tables and figure)."""

from __future__ import annotations

import re
import time
from typing import TYPE_CHECKING, Annotated, Optional

import typer

from domain_pipe.cli import ui
from domain_pipe.cli.options import (
    Common,
    ConfigOpt,
    EnvOpt,
    FieldSetOpt,
    Given,
    PrecisionOpt,
    SharedModelOpt,
    StackOpt,
    command,
    field_options,
    parse_grid_fields,
    parse_list,
    parse_seeds,
    profile_defaults,
    set_overrides,
    stack_seeds,
    with_fields,
)
from domain_pipe.cli.show import headline, print_status
from domain_pipe.core.errors import UserError
from domain_pipe.orchestration import sweep, workflows
from domain_pipe.orchestration.executors import CellResult, Event, ExecutorChoice

if TYPE_CHECKING:
    from rich.table import Table

ExecutorOpt = Annotated[
    str, typer.Option(help="local (processes on this machine) | ray (a Ray cluster).")
]
WorkersOpt = Annotated[
    Optional[int],
    typer.Option(help="local: cells at a time [default: cores // threads, at most the cells]."),
]
AddressOpt = Annotated[
    Optional[str],
    typer.Option(help="ray: the cluster (auto | HOST:PORT) [default: start a local Ray instance]."),
]
CellsDryRunOpt = Annotated[
    bool, typer.Option("--dry-run", help="Show every cell (cached / missing); run nothing.")
]
CpusPerCellOpt = Annotated[float, typer.Option(help="ray: CPUs each cell's task holds.")]
GpusPerCellOpt = Annotated[float, typer.Option(help="ray: GPUs each cell's task holds.")]
_SCORE = re.compile(r"score (\S+)")


@command(dry_run=CellsDryRunOpt)
def sweep_command(
    grid: Annotated[
        Optional[str],
        typer.Argument(
            help="A named grid of stages.yaml (table5, table44, fig8); or give --dataset."
        ),
    ] = None,
    dataset: Annotated[
        Optional[str],
        typer.Option("--dataset", help="Datasets, comma-separated (as train-policy's --dataset)."),
    ] = None,
    env: EnvOpt = None,
    algo: Annotated[
        Optional[str], typer.Option("--algo", help="domain,combo,mopo [default: domain].")
    ] = None,
    lam: Annotated[
        Optional[str],
        typer.Option("--lambda", help="λ values, e.g. 0.1,0.5,1,5 [default: paper per dataset]."),
    ] = None,
    rollout_length: Annotated[
        Optional[str],
        typer.Option(help="H values, e.g. 1,3,5,7 [default: paper per dataset]."),
    ] = None,
    seeds: Annotated[
        Optional[str], typer.Option("--seeds", help="Seeds: 0-4 or 0,2,5 [default: 0].")
    ] = None,
    steps: Annotated[
        Optional[int],
        typer.Option(
            help="Gradient steps of every cell "
            f"[default: {profile_defaults('train-policy', 'method.total_steps')}]."
        ),
    ] = None,
    precision: PrecisionOpt = None,
    stack: StackOpt = None,
    shared_model: SharedModelOpt = False,
    executor: ExecutorOpt = "local",
    workers: WorkersOpt = None,
    address: AddressOpt = None,
    cpus_per_cell: CpusPerCellOpt = 1.0,
    gpus_per_cell: GpusPerCellOpt = 0.0,
    grid_fields: Annotated[
        Optional[list[str]],
        typer.Option(
            "--grid",
            help="Sweep any parameter too: FIELD=V1,V2 (method.omega_at=state,batch), dotted "
            "as for --set; repeatable (the cells are the product of every list).",
        ),
    ] = None,
    set_: Annotated[
        Optional[list[str]],
        typer.Option(
            "--set",
            help="With --dataset: FIELD=VALUE of every cell (as train-policy's --set). With a "
            "named grid: NODE.PARAM=VALUE of its nodes (as repro's).",
        ),
    ] = None,
    config: ConfigOpt = None,
    *,
    common: Common,
) -> None:
    """Train a grid of cells (datasets × algo × λ × H × seeds × --grid fields), each an
    ordinary train-policy artifact with the key of the equivalent train-policy command (its
    --set for a --grid field): a rerun skips finished cells and resumes interrupted ones; a
    failing cell is reported and the others go on (exit 1). The sweep's table (one row per
    cell) is its own artifact: cells.csv, cells.parquet, summary.md.

    \b
    Examples:
      domain-pipe sweep --dataset toy --algo domain,combo --seeds 0-2
      domain-pipe sweep --dataset toy --grid method.omega_at=state,batch \\
          --grid method.cql_lambda=0.5,5 --seeds 0-1
      domain-pipe sweep --dataset hopper-medium-replay-v2 --lambda 0.1,0.5,1,5 \\
          --rollout-length 1,3,5,7 --seeds 0-4 --workers 4
      domain-pipe sweep table5 --profile smoke
      domain-pipe sweep table44 --executor ray --address auto --store /shared/artifacts
    """
    where = _executor(common, executor, workers, address, cpus_per_cell, gpus_per_cell)
    pipeline, prof = common.open()
    if grid is not None:
        cell_options = (dataset, env, algo, lam, rollout_length, seeds, steps, precision)
        if any(v is not None for v in cell_options) or grid_fields or config or shared_model:
            raise UserError(
                f"{grid} is a named grid: its cells come from stages.yaml; drop --dataset, "
                "--env, --algo, --lambda, --rollout-length, --seeds, --steps, --precision, "
                "--grid, --config and --shared-model (or use --set NODE.PARAM=VALUE)"
            )
        plan = sweep.plan_target(pipeline, grid, prof, set_overrides(set_))
    elif dataset is None:
        raise UserError("give a named grid (table5, table44) or --dataset")
    else:
        cells = sweep.Grid(
            datasets=parse_list(dataset, "--dataset", str),
            algos=parse_list(algo, "--algo", str),
            lambdas=parse_list(lam, "--lambda", float),
            rollout_lengths=parse_list(rollout_length, "--rollout-length", int),
            seeds=tuple(parse_seeds(seeds or "0", "--seeds")),
            env=env,
            options=with_fields(
                {
                    "method.total_steps": ("--steps", steps),
                    "precision": ("--precision", precision),
                },
                field_options(set_, config),
            ),
            fields=parse_grid_fields(grid_fields),
            shared_model=shared_model,
        )
        plan = sweep.plan_grid(pipeline, cells, prof)
    run_grid(common, pipeline, prof, plan, "sweep", grid or "sweep", where, stack)


def _executor(
    common: Common,
    kind: str,
    workers: int | None,
    address: str | None,
    cpus_per_cell: float,
    gpus_per_cell: float,
) -> ExecutorChoice:
    """Where the cells run, from the executor options sweep and robustness share."""
    return ExecutorChoice.from_options(
        kind,
        common.threads,
        workers=workers,
        address=address,
        cpus_per_cell=cpus_per_cell,
        gpus_per_cell=gpus_per_cell,
    )


def run_grid(
    common: Common,
    pipeline: ui.Pipeline,
    prof: str,
    plan: sweep.SweepPlan,
    command: str,
    name: str,
    where: ExecutorChoice,
    stack: bool | None = False,
) -> None:
    """Print the plan (--dry-run), or run the cells with a live view and print the result.

    Args:
        command: the command (``sweep``, ``robustness``): what the store records as the user
            run of every artifact the grid makes.
        name: the grid's name in the plan's heading and the view.
        stack: cells that differ only in the seed as one job each (``stack_seeds``; None: on
            CUDA only).
    """
    if common.dry_run:
        ui.note_if_no_store(pipeline)
        nodes = [p for chain in plan.chains for p in chain]
        nodes += [c.planned for c in plan.cells] + [plan.table]
        print_status(name, prof, pipeline.status(nodes, prof), common.json_out, True, nodes)
        return
    cell_threads, run, warning = where.resolve(len(plan.cells))
    if warning:
        ui.err_console.print(warning, markup=False, highlight=False)
    view = SweepView([c.label for c in plan.cells], quiet=common.json_out)
    ui.err_console.print(
        f"{name}: {len(plan.cells)} cells, {where.kind} executor, {cell_threads} torch "
        "thread(s) per cell",
        markup=False,
        highlight=False,
    )
    hooks = sweep.SweepHooks(ui.RichHooks(), view.event, view.result)
    device = common.compute()
    ui.warn_emulated_bf16(pipeline, [c.planned for c in plan.cells], device)
    with view:
        outcome = sweep.run_sweep(
            pipeline,
            plan,
            prof,
            device,
            run,
            cell_threads,
            hooks,
            stack_seeds(stack, device),
            user=command,
        )
    _finish(plan, outcome, common.json_out, common.debug)


def _finish(
    plan: sweep.SweepPlan, outcome: sweep.SweepOutcome, json_out: bool, debug: bool
) -> None:
    """Print the result (or the failed cells, with tracebacks under --debug) and exit 1 when
    a cell failed."""
    labels = [c.label for c in plan.cells]
    failed = outcome.failed
    if json_out:
        ui.emit_json(
            {
                "cells": [
                    {
                        "label": labels[r.index],
                        "key": r.key,
                        "ok": r.ok,
                        "error": r.error,
                        "cached": r.cached,
                        "metrics": r.metrics,
                    }
                    for r in outcome.results
                ],
                "table": outcome.table.as_json() if outcome.table else None,
            }
        )
    else:
        built = sum(r.ok and not r.cached for r in outcome.results)
        cached = sum(r.cached for r in outcome.results)
        print(f"{built} cell(s) built, {cached} cached, {len(failed)} failed")
        for r in failed:
            stage = plan.cells[r.index].planned.stage.name
            print(f"  failed: {labels[r.index]} ({stage}/{r.key}): {r.error}")
        if outcome.table is not None:
            ui.print_outcome(outcome.table, False)
    if debug:
        for r in failed:
            ui.err_console.print(r.traceback or "", markup=False, highlight=False)
    if failed:
        raise SystemExit(1)


class SweepView:
    """The live table of cells on stderr (state, step, last score, wall time); plain lines
    (start, finish) without a terminal."""

    STATES = {
        "queued": "dim",
        "running": "yellow",
        "done": "green",
        "cached": "cyan",
        "failed": "red",
    }

    def __init__(self, labels: list[str], quiet: bool = False):
        self.labels = labels
        self.state = ["queued"] * len(labels)
        self.step = [""] * len(labels)
        self.progress: list[tuple[float, float] | None] = [None] * len(labels)  # (done, total)
        self.score = [""] * len(labels)
        self.started: list[float | None] = [None] * len(labels)
        self.wall = [""] * len(labels)
        self.quiet = quiet
        from rich.live import Live  # a terminal table: not loaded by commands that refuse

        self.live = (
            Live(self._table(), console=ui.err_console, refresh_per_second=2, transient=False)
            if ui.err_console.is_terminal and not quiet
            else None
        )

    def __enter__(self) -> SweepView:
        if self.live is not None:
            self.live.start()
        return self

    def __exit__(self, *exc) -> None:
        if self.live is not None:
            self.live.update(self._table())
            self.live.stop()

    def event(self, event: Event) -> None:
        index, kind, payload = event
        if kind == "start":
            self.state[index], self.started[index] = "running", time.monotonic()
            self._line(f"cell {index + 1}/{len(self.labels)} running: {self.labels[index]}")
        elif kind == "progress":
            description, completed, total = payload
            self.step[index] = f"{completed:.0f}/{total:.0f}" if total else f"{completed:.0f}"
            self.progress[index] = (float(completed), float(total or 0))
            match = _SCORE.search(description)
            self.score[index] = match.group(1) if match else self.score[index]
        self._refresh()

    def result(self, result: CellResult) -> None:
        i = result.index
        self.state[i] = "failed" if not result.ok else "cached" if result.cached else "done"
        self.wall[i] = f"{result.wall_s:.0f}s"
        if result.ok:
            final = headline(result.metrics or {})
            self.score[i] = "" if final is None else f"{final:.2f}"
            self.step[i] = str((result.metrics or {}).get("steps", self.step[i]))
            what = f"{self.state[i]}: {self.labels[i]} final {self.score[i]}"
        else:
            what = f"failed: {self.labels[i]}: {result.error}"
        self._line(f"cell {i + 1}/{len(self.labels)} {what}")
        self._refresh()

    def _line(self, text: str) -> None:
        if self.live is None and not self.quiet:
            ui.err_console.print(text, markup=False, highlight=False)

    def _refresh(self) -> None:
        if self.live is not None:
            self.live.update(self._table())

    def _table(self) -> Table:
        from rich.table import Table
        from rich.text import Text

        table = Table(title="sweep", expand=False)
        for column in ("cell", "state", "step", "score", "wall", "eta"):
            table.add_column(column)
        now = time.monotonic()
        for i, label in enumerate(self.labels):
            wall, eta = self.wall[i], ""
            if self.state[i] == "running" and self.started[i] is not None:
                elapsed = now - self.started[i]
                wall, eta = f"{elapsed:.0f}s", self._eta(i, elapsed)
            cells = (label, self.state[i], self.step[i], self.score[i], wall, eta)
            style = self.STATES[self.state[i]]  # Text, not markup: a label may hold brackets
            table.add_row(*(Text(c, style=style if n == 1 else "") for n, c in enumerate(cells)))
        return table

    def _eta(self, i: int, elapsed: float) -> str:
        """Time left of a running cell at its rate so far ("" before its first progress)."""
        if self.progress[i] is None:
            return ""
        completed, total = self.progress[i]
        if completed <= 0 or total <= completed:
            return ""
        return f"{elapsed * (total - completed) / completed:.0f}s"


PAPER_GRAVITY = "0.5,1,2,3,4,5"
PAPER_FRICTION = "0.5,0.75,1,1.25,1.5"
PAPER_EPSILON = "0,0.05,0.1,0.15,0.2"


@command(dry_run=CellsDryRunOpt)
def robustness_command(
    policy: Annotated[
        str, typer.Option("--policy", help="Key of a train-policy artifact (MuJoCo data).")
    ],
    gravity: Annotated[
        str, typer.Option(help="Gravity scales of the physics grid (× the env's own).")
    ] = PAPER_GRAVITY,
    friction: Annotated[
        str, typer.Option(help="Friction scales of the physics grid (× every geom's own).")
    ] = PAPER_FRICTION,
    attacks: Annotated[
        str, typer.Option(help="Observation attacks: ra,ad (none: physics grid only).")
    ] = "ra,ad",
    epsilon: Annotated[
        str, typer.Option(help="Attack scales ε, in per-dimension observation stds.")
    ] = PAPER_EPSILON,
    episodes: Annotated[
        Optional[int],
        typer.Option(
            help="Episodes per cell (> 0) "
            f"[default: {profile_defaults('eval-robustness', 'episodes')}]."
        ),
    ] = None,
    seed: Annotated[
        Optional[int], typer.Option("--seed", help="Seeds every cell's resets and δ [default: 0].")
    ] = None,
    executor: ExecutorOpt = "local",
    workers: WorkersOpt = None,
    address: AddressOpt = None,
    cpus_per_cell: CpusPerCellOpt = 1.0,
    gpus_per_cell: GpusPerCellOpt = 0.0,
    set_: FieldSetOpt = None,
    config: ConfigOpt = None,
    *,
    common: Common,
) -> None:
    """Test one policy's robustness (the paper's Figure 8): its normalised score under a
    gravity × friction grid, and under RA and AD observation attacks over ε. Each cell is its
    own cached artifact (eval-robustness); the tables and the figure are the robustness
    artifact.

    \b
    Examples:
      domain-pipe robustness --policy 3f2a... --profile smoke
      domain-pipe robustness --policy 3f2a... --gravity 1,2 --friction 1 --attacks none
    """
    where = _executor(common, executor, workers, address, cpus_per_cell, gpus_per_cell)
    pipeline, prof = common.open()
    trained = workflows.stored_artifact(pipeline, "train-policy", "--policy", policy)
    env_name = (trained.manifest.get("dataset") or {}).get("env")
    if env_name in (None, "toy"):
        raise UserError(f"--policy {policy}: trained on {env_name} data; Fig. 8 needs MuJoCo")
    used = trained.manifest["inputs"]["dataset"]
    data = pipeline.store.get(used["stage"], used["key"])
    if data is None:
        raise UserError(f"--policy {policy}: its dataset {used['key']} is not in the store")
    kinds = parse_list(attacks, "--attacks", str)
    if any(k not in ("ra", "ad", "none") for k in kinds):
        raise UserError(f"--attacks {attacks!r}: expected ra, ad or none")
    per_cell = with_fields(
        {"episodes": ("--episodes", episodes), "seed": ("--seed", seed)},
        field_options(set_, config),  # any other eval-robustness field (ad_steps, ...)
    )
    physics = [
        (f"gravity×{g:g} friction×{f:g}", {"gravity": g, "friction": f})
        for g in parse_list(gravity, "--gravity", float)
        for f in parse_list(friction, "--friction", float)
    ]
    attacked = [
        (f"{k.upper()} ε={e:g}", {"attack": k, "epsilon": e})
        for k in kinds
        if k != "none"
        for e in parse_list(epsilon, "--epsilon", float)
    ]
    shared = Given(per_cell).values
    names = Given(
        {
            **per_cell,
            "gravity": ("--gravity", None),
            "friction": ("--friction", None),
            "epsilon": ("--epsilon", None),
        }
    )
    with names.named():
        plan = sweep.plan_given(
            pipeline,
            prof,
            "eval-robustness",
            [(label, {**shared, **v}) for label, v in physics + attacked],
            {"policy": trained, "dataset": data},
            "robustness",
        )
    run_grid(common, pipeline, prof, plan, "robustness", f"robustness of {trained.key}", where)
