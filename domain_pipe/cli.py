"""The ``domain-pipe`` command line: parse options, call the pipeline, print the result.

Results go to stdout (one JSON object with --json); logs and progress go to stderr.
Exit codes: 0 success or up to date, 1 a stage failed, 2 a usage or input error.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from . import ui, workflows
from .data.validate import check_dims, describe
from .errors import UserError
from .store.gc import remove_garbage
from .store.pipeline import PipelineError

app = typer.Typer(
    name="domain-pipe",
    help="DOMAIN (mildly conservative model-based offline RL) as a content-hashed pipeline. "
    "Every table and figure of the paper is a target of stages.yaml; `repro TARGET` "
    "rebuilds only what changed.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"]},
)

StoreOpt = Annotated[
    Optional[Path],
    typer.Option(
        "--store", help="Artifact store directory [default: $DOMAIN_PIPE_STORE or ./artifacts]."
    ),
]
ProfileOpt = Annotated[
    Optional[str],
    typer.Option(
        "--profile",
        help="Budget profile: paper | cpu | smoke [default: stages.yaml's default_profile].",
    ),
]
SeedOpt = Annotated[
    Optional[int],
    typer.Option(
        "--seed", help="Seed for every stage that has a seed parameter [default: the profile's]."
    ),
]
JsonOpt = Annotated[
    bool, typer.Option("--json", help="Print one JSON object on stdout; logs go to stderr.")
]
DebugOpt = Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")]
DeviceOpt = Annotated[str, typer.Option("--device", help="auto | cpu | cuda.")]
DryRunOpt = Annotated[
    bool,
    typer.Option(
        "--dry-run",
        help="Print the plan (each stage cached / stale / missing, with keys); run nothing.",
    ),
]
SetOpt = Annotated[
    Optional[list[str]],
    typer.Option("--set", help="Override a node parameter: NODE.PARAM=VALUE (repeatable)."),
]


def _profile(pipeline: ui.Pipeline, profile: str | None) -> str:
    return pipeline.check_profile(profile or pipeline.spec.default_profile)


def _given(values: dict) -> dict:
    """The options the user gave (None: not given, the params' own default applies)."""
    return {k: v for k, v in values.items() if v is not None}


def _overrides(items: list[str] | None) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for item in items or []:
        lhs, sep, value = item.partition("=")
        node, dot, param = lhs.partition(".")  # node names have no dots; params may (sac.lr_actor)
        if not (sep and dot and node and param):
            raise PipelineError(f"--set {item!r}: expected NODE.PARAM=VALUE")
        out.setdefault(node, {})[param] = value
    return out


@app.command("make-dataset")
def make_dataset(
    env: Annotated[
        str,
        typer.Argument(help="toy (the paper's toy MDP, Table 4), hopper, halfcheetah or walker2d."),
    ],
    level: Annotated[
        Optional[str],
        typer.Argument(
            help="MuJoCo only: random | medium | medium-replay | expert | medium-expert."
        ),
    ] = None,
    transitions: Annotated[
        Optional[int],
        typer.Option(
            help=(
                "Transitions per rollout [default: the profile's]; "
                "medium-replay takes the SAC replay as is."
            )
        ),
    ] = None,
    episode_length: Annotated[Optional[int], typer.Option(help="Toy: steps per episode.")] = None,
    behaviour_std: Annotated[
        Optional[float], typer.Option(help="Toy: std of the behaviour policy.")
    ] = None,
    minari: Annotated[
        bool, typer.Option("--minari", help="Also write a Minari dataset (its own artifact).")
    ] = False,
    store: StoreOpt = None,
    profile: ProfileOpt = None,
    seed: SeedOpt = None,
    dry_run: DryRunOpt = False,
    device: DeviceOpt = "auto",
    json_out: JsonOpt = False,
    debug: DebugOpt = False,
) -> None:
    """Build an offline dataset in D4RL HDF5 layout (cached by its parameters).

    MuJoCo levels follow D4RL: one online SAC run per env (itself a cached, resumable stage)
    gives the medium snapshot (first evaluation at >= 1/3 of the final return), the expert
    (final) policy and the replay buffer; behaviour actions are sampled, not the mean.
    """
    with ui.exit_codes(debug):
        pipeline = ui.open_pipeline(store)
        prof = _profile(pipeline, profile)
        toy_only = {"episode_length": episode_length, "behaviour_std": behaviour_std}
        if env != "toy" and any(v is not None for v in toy_only.values()):
            raise UserError("--episode-length and --behaviour-std apply to the toy MDP only")
        values = _given({"transitions": transitions, "seed": seed, **toy_only})
        plan = workflows.plan_generated(pipeline, env, level, prof, values)
        if dry_run:
            return _show_plan(pipeline, "make-dataset", prof, plan, json_out)
        dev, hooks = ui.resolve_device(device), ui.RichHooks()
        outcome = pipeline.run(plan, prof, dev, hooks)[-1]
        if minari:
            exported = workflows.export_minari(pipeline, outcome, prof, dev, hooks)
            ui.err_console.print(f"minari dataset: {exported.ref.file('minari')}")
        ui.print_outcome(outcome, json_out)


dataset_app = typer.Typer(
    help="Describe or check a dataset: a file, a Minari id or a name.", no_args_is_help=True
)
app.add_typer(dataset_app, name="dataset")
DatasetArg = Annotated[
    str,
    typer.Argument(
        help=(
            "A D4RL .hdf5 path, a Minari dataset dir or id, 'toy', or a name like hopper-medium-v2."
        )
    ),
]
EnvOpt = Annotated[
    Optional[str],
    typer.Option(
        "--env",
        help=(
            "Check dims against this env (hopper, halfcheetah, walker2d, toy) "
            "[default: from the name]."
        ),
    ),
]


def _load(dataset: str, env: str | None, store, profile, device) -> workflows.LoadedDataset:
    pipeline = ui.open_pipeline(store)
    loaded = workflows.load_dataset(
        pipeline, dataset, _profile(pipeline, profile), ui.resolve_device(device), ui.RichHooks()
    )
    env = env or loaded.source.env
    if env is not None:
        check_dims(loaded.batch, env)
    ui.err_console.print(f"dataset {loaded.source.describe()}")
    return loaded


@dataset_app.command("info")
def dataset_info(
    dataset: DatasetArg,
    env: EnvOpt = None,
    store: StoreOpt = None,
    profile: ProfileOpt = None,
    device: DeviceOpt = "auto",
    json_out: JsonOpt = False,
    debug: DebugOpt = False,
) -> None:
    """Transitions, episodes, dims, returns of complete episodes, normalised score, source."""
    with ui.exit_codes(debug):
        loaded = _load(dataset, env, store, profile, device)
        info = describe(loaded.batch, env or loaded.source.env)
        if json_out:
            ui.emit_json(info)
            return
        r = info["returns"]
        print(f"source:      {info['source']}")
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
        print(
            f"normalized:  {'n/a (no D4RL reference returns)' if score is None else f'{score:.2f}'}"
        )


@dataset_app.command("validate")
def dataset_validate(
    dataset: DatasetArg,
    env: EnvOpt = None,
    store: StoreOpt = None,
    profile: ProfileOpt = None,
    device: DeviceOpt = "auto",
    json_out: JsonOpt = False,
    debug: DebugOpt = False,
) -> None:
    """Check a dataset: readable, all keys, equal lengths, finite, non-empty, env dims (exit 2 if
    not)."""
    with ui.exit_codes(debug):
        loaded = _load(dataset, env, store, profile, device)
        if json_out:
            ui.emit_json(
                {"valid": True, "source": loaded.batch.source, "transitions": len(loaded.batch)}
            )
        else:
            print(f"ok: {loaded.batch.source} ({len(loaded.batch)} transitions)")


DatasetOpt = Annotated[
    str,
    typer.Option(
        "--dataset",
        help="A D4RL .hdf5 path, a Minari dir or id, 'toy', or a name like hopper-medium-v2 "
        "(local D4RL file, else local Minari, else generated on demand).",
    ),
]


@app.command("fit-model")
def fit_model(
    dataset: DatasetOpt,
    max_epochs: Annotated[
        Optional[int],
        typer.Option(help="Epoch cap [default: the profile's; none = early stopping]."),
    ] = None,
    lr: Annotated[
        Optional[float], typer.Option(help="Adam learning rate [default 1e-4, the paper's].")
    ] = None,
    store: StoreOpt = None,
    profile: ProfileOpt = None,
    seed: SeedOpt = None,
    dry_run: DryRunOpt = False,
    device: DeviceOpt = "auto",
    json_out: JsonOpt = False,
    debug: DebugOpt = False,
) -> None:
    """Train the Gaussian dynamics ensemble (7 members, 5 elites; docs/design.md §4) on a
    dataset."""
    with ui.exit_codes(debug):
        pipeline = ui.open_pipeline(store)
        prof = _profile(pipeline, profile)
        values = _given({"ensemble.max_epochs": max_epochs, "ensemble.lr": lr, "seed": seed})
        plan = workflows.plan_fit_model(pipeline, dataset, prof, values)
        if dry_run:
            return _show_plan(pipeline, "fit-model", prof, plan, json_out)
        outcome = pipeline.run(plan, prof, ui.resolve_device(device), ui.RichHooks())[-1]
        ui.print_outcome(outcome, json_out)


@app.command("eval-model-error")
def eval_model_error(
    dataset: DatasetOpt,
    policy: Annotated[
        Optional[str], typer.Option(help="bc (behaviour cloning) | random [default: bc].")
    ] = None,
    agent: Annotated[
        Optional[str],
        typer.Option(
            help="Key of a train-policy artifact whose (deterministic) policy picks the actions."
        ),
    ] = None,
    starts: Annotated[Optional[int], typer.Option(help="Initial states from env.reset().")] = None,
    store: StoreOpt = None,
    profile: ProfileOpt = None,
    seed: SeedOpt = None,
    dry_run: DryRunOpt = False,
    device: DeviceOpt = "auto",
    json_out: JsonOpt = False,
    debug: DebugOpt = False,
) -> None:
    """Cumulative model error vs the true simulator for H = 1, 3, 5, 7 (paper Fig. 4)."""
    with ui.exit_codes(debug):
        pipeline = ui.open_pipeline(store)
        prof = _profile(pipeline, profile)
        values = _given({"policy": policy, "starts": starts, "seed": seed})
        if agent is not None and policy is not None:
            raise UserError("give --policy or --agent, not both")
        given = {"policy": workflows.agent_input(pipeline, agent)} if agent is not None else {}
        if given:
            values["policy"] = "agent"
        plan = workflows.plan_on_model(pipeline, "eval-model-error", dataset, prof, values, given)
        if dry_run:
            return _show_plan(pipeline, "eval-model-error", prof, plan, json_out)
        outcome = pipeline.run(
            plan, prof, ui.resolve_device(device), ui.RichHooks(), given=list(given.values())
        )[-1]
        ui.print_outcome(outcome, json_out)
        if not json_out:
            for row in outcome.ref.manifest["metrics"]["rows"]:
                print(
                    f"  H={row['horizon']}: {row['mean']:.4g} ± {row['std']:.3g} "
                    f"({row['starts']} starts)"
                )


@app.command("train-policy")
def train_policy(
    dataset: Annotated[
        Optional[str],
        typer.Option(
            "--dataset", help="Dataset (as for fit-model) [default: ENV-medium-v2 with --env]."
        ),
    ] = None,
    env: Annotated[
        Optional[str], typer.Option("--env", help="hopper | halfcheetah | walker2d | toy.")
    ] = None,
    algo: Annotated[
        Optional[str], typer.Option("--algo", help="domain | combo | mopo [default: domain].")
    ] = None,
    lam: Annotated[
        Optional[float],
        typer.Option("--lambda", help="λ of the critic penalty [default: paper §5.1 per dataset]."),
    ] = None,
    rollout_length: Annotated[
        Optional[int], typer.Option(help="H [default: paper §5.1 per dataset].")
    ] = None,
    omega: Annotated[
        Optional[str], typer.Option(help="kl | ratio | uniform [default: kl; uniform = COMBO].")
    ] = None,
    td_weight: Annotated[
        Optional[str], typer.Option(help="none | ratio (H2O-style TD weights).")
    ] = None,
    steps: Annotated[
        Optional[int], typer.Option(help="Gradient steps [default: the profile's].")
    ] = None,
    store: StoreOpt = None,
    profile: ProfileOpt = None,
    seed: SeedOpt = None,
    dry_run: DryRunOpt = False,
    device: DeviceOpt = "auto",
    json_out: JsonOpt = False,
    debug: DebugOpt = False,
) -> None:
    """Train DOMAIN (or COMBO / MOPO) offline; evaluate in the true env every epoch.

    The score is the mean normalised score of the last 5 evaluations (never the best).
    """
    with ui.exit_codes(debug):
        if dataset is None and env is None:
            raise UserError("give --dataset or --env")
        spec = dataset or ("toy" if env == "toy" else f"{env}-medium-v2")
        pipeline = ui.open_pipeline(store)
        prof = _profile(pipeline, profile)
        values = _given(
            {
                "method.algo": algo,
                "method.cql_lambda": lam,
                "method.rollout_length": rollout_length,
                "method.omega": omega,
                "method.td_weight": td_weight,
                "method.total_steps": steps,
                "seed": seed,
            }
        )
        plan = workflows.plan_on_model(pipeline, "train-policy", spec, prof, values)
        if dry_run:
            return _show_plan(pipeline, "train-policy", prof, plan, json_out)
        outcome = pipeline.run(plan, prof, ui.resolve_device(device), ui.RichHooks())[-1]
        ui.print_outcome(outcome, json_out)
        if not json_out:
            _print_final_score(outcome.ref.manifest["metrics"])


def _print_final_score(metrics: dict) -> None:
    """train-policy's result line: the normalised score (or the return without one)."""
    scored = metrics["final_score"] is not None
    shown = metrics["final_score"] if scored else metrics["final_return"]
    what = "normalised score" if scored else "return"
    print(f"  final {what}: {shown:.2f} ({metrics['score_of']})" if shown is not None else "")


@app.command()
def repro(
    target: Annotated[str, typer.Argument(help="A target or node of stages.yaml (e.g. toy).")],
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Show what would run; run nothing.")
    ] = False,
    set_: SetOpt = None,
    store: StoreOpt = None,
    profile: ProfileOpt = None,
    seed: SeedOpt = None,
    device: DeviceOpt = "auto",
    json_out: JsonOpt = False,
    debug: DebugOpt = False,
) -> None:
    """Build a target: run every stale or missing stage upstream first, reuse the rest."""
    with ui.exit_codes(debug):
        pipeline = ui.open_pipeline(store)
        prof = _profile(pipeline, profile)
        plan = pipeline.plan(target, prof, _overrides(set_), seed)
        if dry_run:
            statuses = pipeline.status(plan, prof)
            _print_status(target, prof, statuses, json_out, why=True)
            return
        outcomes = pipeline.run(plan, prof, ui.resolve_device(device), ui.RichHooks())
        ran = sum(not o.cached for o in outcomes)
        if json_out:
            ui.emit_json(
                {
                    "target": target,
                    "profile": prof,
                    "ran": ran,
                    "stages": [o.as_json() for o in outcomes],
                }
            )
            return
        for o in outcomes:
            print(
                f"{'cached' if o.cached else 'built ':<6}  {o.node:<24} {o.ref.stage}/{o.ref.key}"
            )
        verdict = (
            "up to date, nothing ran (all cached)"
            if ran == 0
            else f"{ran} stage(s) ran, {len(outcomes) - ran} cached"
        )
        print(f"{target} [{prof}]: {verdict}")


def _show_plan(pipeline: ui.Pipeline, command: str, profile: str, plan, json_out: bool) -> None:
    """A stage command's --dry-run: its whole chain, upstream first, with states and keys."""
    _print_status(command, profile, pipeline.status(plan, profile), json_out, why=True)


def _print_status(target: str, profile: str, statuses, json_out: bool, why: bool) -> None:
    if json_out:
        ui.emit_json({"target": target, "profile": profile, "stages": [vars(s) for s in statuses]})
        return
    for s in statuses:
        reason = f"  ({s.why})" if why and s.why else ""
        print(f"{s.state:<8} {s.node:<24} {s.stage}/{s.key}{reason}")


@app.command()
def status(
    target: Annotated[str, typer.Argument(help="A target or node of stages.yaml.")],
    why: Annotated[
        bool, typer.Option("--why", help="Name the first field that differs from the cached run.")
    ] = False,
    set_: SetOpt = None,
    store: StoreOpt = None,
    profile: ProfileOpt = None,
    seed: SeedOpt = None,
    json_out: JsonOpt = False,
    debug: DebugOpt = False,
) -> None:
    """Each stage of a target: cached, stale or missing (and why, with --why). Runs nothing."""
    with ui.exit_codes(debug):
        pipeline = ui.open_pipeline(store)
        prof = _profile(pipeline, profile)
        plan = pipeline.plan(target, prof, _overrides(set_), seed)
        _print_status(target, prof, pipeline.status(plan, prof), json_out, why)


@app.command()
def dag(
    target: Annotated[str, typer.Argument(help="A target or node of stages.yaml.")],
    store: StoreOpt = None,
    profile: ProfileOpt = None,
    debug: DebugOpt = False,
) -> None:
    """Print a target's graph as a mermaid flowchart, with each node's state."""
    with ui.exit_codes(debug):
        pipeline = ui.open_pipeline(store)
        prof = _profile(pipeline, profile)
        plan = pipeline.plan(target, prof)
        print(pipeline.mermaid(plan, pipeline.status(plan, prof)))


@app.command()
def verify(store: StoreOpt = None, json_out: JsonOpt = False, debug: DebugOpt = False) -> None:
    """Re-hash every artifact against its manifest; exit 1 if any file is corrupt or missing."""
    with ui.exit_codes(debug):
        pipeline = ui.open_pipeline(store)
        count = sum(1 for _ in pipeline.store.artifacts())
        problems = pipeline.store.verify()
        if json_out:
            ui.emit_json({"artifacts": count, "problems": problems})
        else:
            for line in problems:
                print(line)
            print(f"{count} artifact(s) checked, {len(problems)} problem(s)")
        if problems:
            raise SystemExit(1)


@app.command()
def gc(
    dry_run: Annotated[
        bool, typer.Option("--dry-run/--delete", help="List (default) or delete.")
    ] = True,
    store: StoreOpt = None,
    json_out: JsonOpt = False,
    debug: DebugOpt = False,
) -> None:
    """Remove what no target of stages.yaml reaches (under any profile): artifacts, scratch
    areas of unfinished runs nobody is building, and temp dirs of dead processes."""
    with ui.exit_codes(debug):
        pipeline = ui.open_pipeline(store)
        garbage = pipeline.garbage()
        doomed, strays = garbage.artifacts, garbage.leftovers
        if not dry_run:
            remove_garbage(pipeline.store, garbage)
        verb = "would remove" if dry_run else "removed"
        if json_out:
            ui.emit_json(
                {
                    "dry_run": dry_run,
                    "artifacts": [f"{r.stage}/{r.key}" for r in doomed],
                    "stray": [str(p) for p in strays],
                }
            )
            return
        for ref in doomed:
            print(f"{verb} {ref.stage}/{ref.key}")
        for path in strays:
            print(f"{verb} {path}")
        print(
            f"{verb} {len(doomed)} artifact(s) and {len(strays)} leftover dir(s)"
            + (" (dry run: pass --delete to remove)" if dry_run else "")
        )


def main() -> None:
    """Console entry point: usage errors become one line and exit code 2."""
    usage_error = typer.BadParameter.__mro__[1]  # click's UsageError (vendored by new typers)
    try:
        code = app(standalone_mode=False)
    except usage_error as e:
        cmd = e.ctx.command_path if e.ctx else "domain-pipe"
        ui.fail(f"{e.format_message()} (see '{cmd} --help')", 2)
    except typer.Abort:
        raise SystemExit(130) from None
    raise SystemExit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
