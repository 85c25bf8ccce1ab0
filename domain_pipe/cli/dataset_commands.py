"""``dataset info`` and ``dataset validate``: read a dataset, never build one."""

from __future__ import annotations

import shlex
from typing import Annotated

import typer

from domain_pipe.cli import ui
from domain_pipe.cli.options import Common, EnvOpt, command
from domain_pipe.core.errors import UserError
from domain_pipe.data.validate import describe
from domain_pipe.orchestration import workflows

dataset_app = typer.Typer(
    help="Describe or check a dataset: a file, a Minari id or a name. Never builds anything.",
    no_args_is_help=True,
)
DatasetArg = Annotated[
    str,
    typer.Argument(
        help="A D4RL .hdf5 path, a Minari dataset dir or id, 'toy', or a name like "
        "hopper-medium-v2."
    ),
]


def _inspect(dataset: str, env: str | None, common: Common) -> workflows.DatasetState:
    pipeline, profile = common.open()
    return workflows.inspect_dataset(pipeline, dataset, profile, env)


def _not_built(dataset: str, state: workflows.DatasetState, common: Common) -> str:
    """What ``make-dataset`` would build for a generated dataset not in the store yet."""
    env, level = state.source.env, state.source.level
    where = f" --profile {common.profile}" if common.profile else ""
    where += f" --store {shlex.quote(str(ui.store_root(common.store)))}"
    command = f"domain-pipe make-dataset {env}{' ' + level if level else ''}{where}"
    return (
        f"{dataset} is generated data not built in this store yet; `{command}` builds it "
        f"({len(state.missing)} stage(s): {', '.join(state.missing)})"
    )


@dataset_app.command("info")
@command(omit=("dry_run", "device", "threads"))
def dataset_info(
    dataset: DatasetArg,
    env: EnvOpt = None,
    *,
    common: Common,
) -> None:
    """Transitions, episodes, dims, returns of complete episodes, normalised score, source;
    for generated MuJoCo data, the SAC run behind it (steps, cap, the expert level reached).
    For generated data not built yet: what would be built, and the command that builds it.

    \b
    Examples:
      domain-pipe dataset info ~/.d4rl/datasets/hopper_medium-v2.hdf5
      domain-pipe dataset info hopper-medium-v2 --profile smoke
    """
    state = _inspect(dataset, env, common)
    if state.batch is None:
        message = _not_built(dataset, state, common)
        if common.json_out:
            ui.emit_json({"built": False, "would_build": state.missing, "message": message})
        else:
            print(message)
        return
    info = describe(state.batch, state.env)
    if common.json_out:
        behaviour = {"behaviour": state.behaviour} if state.behaviour else {}
        ui.emit_json({"built": True, "env": state.env, **info, **behaviour})
        return
    r = info["returns"]
    print(f"source:      {info['source']}")
    print(f"env:         {state.env}")
    print(
        f"transitions: {info['transitions']}   episodes: {info['episodes']}   "
        f"obs_dim: {info['obs_dim']}   act_dim: {info['act_dim']}"
    )
    if r["mean"] is not None:
        print(
            f"returns:     mean {r['mean']:.2f}  std {r['std']:.2f}  "
            f"min {r['min']:.2f}  max {r['max']:.2f}"
        )
    score = info["normalized_score"]
    print(f"normalized:  {'n/a (no D4RL reference returns)' if score is None else f'{score:.2f}'}")
    if state.behaviour:
        print(f"behaviour:   {behaviour_text(state.behaviour)}")


def behaviour_text(behaviour: dict) -> str:
    """``SAC run 1a2b3c4d: expert return 3110.5 (score 95.6) after 312000 of 400000 steps,
    target 93 reached; snapshot: medium at step 40000``: the online run behind generated data."""
    from domain_pipe.stages.train_sac_online import reached_text

    snapshots = ", ".join(f"{part} at step {s}" for part, s in behaviour["snapshot_steps"].items())
    return f"SAC run {behaviour['sac'][:8]}: {reached_text(behaviour)}; snapshot: {snapshots}"


@dataset_app.command("validate")
@command(omit=("dry_run", "device", "threads"))
def dataset_validate(
    dataset: DatasetArg,
    env: EnvOpt = None,
    *,
    common: Common,
) -> None:
    """Check a dataset: readable, all keys, equal lengths, finite, non-empty, env dims (exit 2
    if not, or if it is generated data not built yet).

    \b
    Example:
      domain-pipe dataset validate mydata.hdf5 --env hopper
    """
    state = _inspect(dataset, env, common)
    if state.batch is None:
        raise UserError(_not_built(dataset, state, common))
    if state.env_problem is not None:
        raise UserError(f"{dataset}: {state.env_problem}")
    batch = state.batch
    if common.json_out:
        ui.emit_json(
            {"valid": True, "env": state.env, "source": batch.source, "transitions": len(batch)}
        )
    else:
        print(f"ok: {batch.source} ({len(batch)} transitions, env {state.env})")
