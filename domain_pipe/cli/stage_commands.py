"""The stage commands: make-dataset, fit-model, eval-model-error, train-policy.

Each one checks every option, plans its whole chain (upstream from the graph's own nodes), and
only then runs it; what it builds is recorded as a user run, which ``gc`` keeps.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from domain_pipe.agents.model_based_config import ALGO_NAMES
from domain_pipe.cli import ui
from domain_pipe.cli.options import (
    Common,
    ConfigOpt,
    DatasetOpt,
    EnvOpt,
    FieldSetOpt,
    FitPrecisionOpt,
    Given,
    ModelOpt,
    PrecisionOpt,
    SeedOpt,
    SharedModelOpt,
    StackOpt,
    command,
    field_options,
    parse_seeds,
    profile_defaults,
    stack_seeds,
    with_fields,
)
from domain_pipe.cli.show import headline, precision_text, print_status
from domain_pipe.core.errors import UserError
from domain_pipe.orchestration import workflows
from domain_pipe.store.pipeline import ArtifactRef, PlannedNode


def build(
    common: Common,
    pipeline: ui.Pipeline,
    name: str,
    profile: str,
    plan: list[PlannedNode],
    given: list[ArtifactRef] | None = None,
    stack: bool | None = False,
) -> list[ui.Outcome] | None:
    """Print the plan (--dry-run), or run it as a user run (torch set up only now).

    Args:
        name: the command, for the plan's heading.
        given: stored artifacts the plan uses as they are (--model, --agent).
        stack: train runs that differ only in the seed as one stack (``stack_seeds``; None:
            on CUDA only).
    Returns:
        the outcome of every node of the plan, or None for --dry-run.
    """
    if common.dry_run:
        ui.note_if_no_store(pipeline)
        print_status(name, profile, pipeline.status(plan, profile), common.json_out, True, plan)
        return None
    device = common.compute()
    ui.warn_emulated_bf16(pipeline, plan, device)
    return pipeline.run(
        plan,
        profile,
        device,
        ui.RichHooks(),
        given=given,
        user=name,
        stack=stack_seeds(stack, device),
    )


def build_one(
    common: Common,
    pipeline: ui.Pipeline,
    name: str,
    profile: str,
    plan: list[PlannedNode],
    given: list[ArtifactRef] | None = None,
) -> ui.Outcome | None:
    """``build``, then print the last node's result; returns that outcome (None: --dry-run)."""
    outcomes = build(common, pipeline, name, profile, plan, given)
    if outcomes is None:
        return None
    ui.print_outcome(outcomes[-1], common.json_out)
    return outcomes[-1]


def _given(options: dict[str, tuple], set_: list[str] | None, config: Path | None) -> Given:
    """A command's own options (field path -> (option, value)) over its --config and --set."""
    return Given(with_fields(options, field_options(set_, config)))


@command()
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
            help="Transitions (> 0) [default: toy 1000; MuJoCo "
            f"{profile_defaults('make-dataset-mujoco', 'transitions')}, per rollout]; "
            "medium-replay takes the SAC replay as is."
        ),
    ] = None,
    episode_length: Annotated[
        Optional[int], typer.Option(help="Toy: steps per episode [default: 10].")
    ] = None,
    behaviour_std: Annotated[
        Optional[float], typer.Option(help="Toy: std of the behaviour policy [default: 0.35].")
    ] = None,
    minari: Annotated[
        bool, typer.Option("--minari", help="Also write a Minari dataset (its own artifact).")
    ] = False,
    seed: Annotated[
        Optional[int], typer.Option("--seed", help="Seed (>= 0) of every stage of the chain.")
    ] = None,
    set_: FieldSetOpt = None,
    config: ConfigOpt = None,
    *,
    common: Common,
) -> None:
    """Build an offline dataset in D4RL HDF5 layout (cached by its parameters).

    MuJoCo levels follow D4RL: one online SAC run per env (itself a cached, resumable stage)
    gives the medium snapshot (first evaluation at >= 1/3 of the final return), the expert
    (final) policy and the replay buffer; behaviour actions are sampled, not the mean.

    \b
    Examples:
      domain-pipe make-dataset toy
      domain-pipe make-dataset hopper medium --profile smoke --dry-run
    """
    pipeline, prof = common.open()
    toy_only = {"episode_length": episode_length, "behaviour_std": behaviour_std}
    if env != "toy" and any(v is not None for v in toy_only.values()):
        raise UserError("--episode-length and --behaviour-std apply to the toy MDP only")
    given = _given(
        {
            "transitions": ("--transitions", transitions),
            "seed": ("--seed", seed),
            "episode_length": ("--episode-length", episode_length),
            "behaviour_std": ("--behaviour-std", behaviour_std),
        },
        set_,
        config,
    )
    with given.named():
        plan = workflows.plan_generated(pipeline, env, level, prof, given.values)
    outcome = build_one(common, pipeline, "make-dataset", prof, plan)
    if outcome is not None and minari:
        exported = workflows.export_minari(
            pipeline, outcome, prof, common.compute(), ui.RichHooks()
        )
        ui.err_console.print(f"minari dataset: {exported.ref.file('minari')}")


@command()
def fit_model(
    dataset: DatasetOpt,
    env: EnvOpt = None,
    max_epochs: Annotated[
        Optional[int],
        typer.Option(
            help="Epoch cap (> 0) "
            f"[default: {profile_defaults('fit-model', 'ensemble.max_epochs')}; none = early "
            "stopping]."
        ),
    ] = None,
    lr: Annotated[
        Optional[float],
        typer.Option(
            help="Adam learning rate (> 0) [default: cpu 1e-3, paper and smoke 1e-4 (the paper's)]."
        ),
    ] = None,
    precision: FitPrecisionOpt = None,
    seed: SeedOpt = None,
    set_: FieldSetOpt = None,
    config: ConfigOpt = None,
    *,
    common: Common,
) -> None:
    """Train the Gaussian dynamics ensemble (7 members, 5 elites; docs/design.md §4) on a
    dataset.

    \b
    Examples:
      domain-pipe fit-model --dataset toy
      domain-pipe fit-model --dataset ~/data/mydata.hdf5 --env hopper --profile smoke
    """
    pipeline, prof = common.open()
    given = _given(
        {
            "ensemble.max_epochs": ("--max-epochs", max_epochs),
            "ensemble.lr": ("--lr", lr),
            "precision": ("--precision", precision),
            "seed": ("--seed", seed),
        },
        set_,
        config,
    )
    with given.named():
        plan = workflows.plan_fit_model(pipeline, dataset, prof, given.values, env)
    build_one(common, pipeline, "fit-model", prof, plan)


@command()
def eval_model_error(
    dataset: DatasetOpt,
    env: EnvOpt = None,
    policy: Annotated[
        Optional[str], typer.Option(help="bc (behaviour cloning) | random [default: bc].")
    ] = None,
    agent: Annotated[
        Optional[str],
        typer.Option(
            help="Key of a train-policy artifact (of the same env) whose deterministic policy "
            "picks the actions."
        ),
    ] = None,
    model: ModelOpt = None,
    starts: Annotated[
        Optional[int], typer.Option(help="Initial states from env.reset() (> 0) [default: 200].")
    ] = None,
    seed: SeedOpt = None,
    set_: FieldSetOpt = None,
    config: ConfigOpt = None,
    *,
    common: Common,
) -> None:
    """Cumulative model error vs the true simulator for H = 1, 3, 5, 7 (the paper's Figure 4).

    \b
    Examples:
      domain-pipe eval-model-error --dataset hopper-medium-v2 --profile smoke
      domain-pipe eval-model-error --dataset hopper-medium-v2 --agent KEY
    """
    if agent is not None and policy is not None:
        raise UserError("give --policy or --agent, not both")
    pipeline, prof = common.open()
    given = _given(
        {
            "policy": ("--policy", policy),
            "starts": ("--starts", starts),
            "seed": ("--seed", seed),
        },
        set_,
        config,
    )
    extra = {}
    if agent is not None:
        trained = workflows.stored_artifact(pipeline, "train-policy", "--agent", agent)
        extra["policy"] = ("--agent", trained)
        given.values["policy"] = "agent"
    fitted = model and workflows.stored_artifact(pipeline, "fit-model", "--model", model)
    with given.named():
        plan = workflows.plan_on_model(
            pipeline, "eval-model-error", dataset, prof, given.values, extra, env, fitted
        )
    refs = [ref for _, ref in extra.values()] + ([fitted] if fitted else [])
    outcome = build_one(common, pipeline, "eval-model-error", prof, plan, refs)
    if outcome is not None and not common.json_out:
        for row in outcome.ref.manifest["metrics"]["rows"]:
            print(
                f"  H={row['horizon']}: {row['mean']:.4g} ± {row['std']:.3g} "
                f"({row['starts']} starts)"
            )


@command()
def train_policy(
    dataset: Annotated[
        Optional[str],
        typer.Option(
            "--dataset", help="Dataset (as for fit-model) [default: ENV-medium-v2 with --env]."
        ),
    ] = None,
    env: EnvOpt = None,
    algo: Annotated[
        Optional[str],
        typer.Option(
            "--algo",
            help="domain | combo | mopo | bc [default: domain]; combo and mopo run as their "
            "authors ran them (published settings, per-dataset H and β / c; docs/design.md "
            "§5.3) on DOMAIN's engine; COMBO's penalty with DOMAIN's settings is --algo domain "
            "--omega uniform; bc: behaviour cloning on the dataset alone (stage train-bc, no "
            "model; --steps, --seed(s), --set method.* only).",
        ),
    ] = None,
    lam: Annotated[
        Optional[float],
        typer.Option(
            "--lambda",
            help="λ (>= 0) of the critic penalty [default: per dataset, the paper's §5.1 λ "
            "or COMBO's β].",
        ),
    ] = None,
    rollout_length: Annotated[
        Optional[int], typer.Option(help="H (> 0) [default: paper §5.1 per dataset].")
    ] = None,
    omega: Annotated[
        Optional[str],
        typer.Option(
            help="kl | kl3 | ratio | uniform | oracle: g from mean ℓ, from the k3 KL estimator, "
            "or the clipped ratio; oracle: g the simulator's true error of each stored model "
            "pair, at the state reading only (MuJoCo and the toy; no discriminators) "
            "[default: kl; uniform = COMBO; MOPO: none]."
        ),
    ] = None,
    omega_at: Annotated[
        Optional[str],
        typer.Option(
            help="state | action | batch | factored: where ω weighs the penalty: the stored "
            "pair's state, every penalty action, one LSE over the batch (Eq. 9), or g's mass "
            "per state and its shape within it; with --omega uniform, each reading's control "
            "[default: batch; COMBO and MOPO: state]."
        ),
    ] = None,
    penalty_states: Annotated[
        Optional[str],
        typer.Option(
            help="model | mix: states of the penalty's LSE, model rows or every row (published "
            "COMBO's ρ) [default: model]."
        ),
    ] = None,
    backup: Annotated[
        Optional[str],
        typer.Option(
            help="entropy | deterministic: subtract α·log π in the TD target (Eq. 6) or not "
            "[default: entropy]."
        ),
    ] = None,
    td_weight: Annotated[
        Optional[str], typer.Option(help="none | ratio (H2O-style TD weights) [default: none].")
    ] = None,
    steps: Annotated[
        Optional[int],
        typer.Option(
            help="Gradient steps (> 0) "
            f"[default: {profile_defaults('train-policy', 'method.total_steps')}]."
        ),
    ] = None,
    compile_update: Annotated[
        Optional[bool],
        typer.Option(
            "--compile/--eager",
            help="torch.compile each update (CUDA graphs on a GPU; float-level differences "
            "from eager, so a separate artifact) [default: eager].",
        ),
    ] = None,
    precision: PrecisionOpt = None,
    model: ModelOpt = None,
    seed: SeedOpt = None,
    seeds: Annotated[
        Optional[str],
        typer.Option(
            "--seeds",
            help="Several seeds (0-4, 0,2,5) in one process on one dataset: one artifact per "
            "seed, the same as that seed's --seed run (equal within float tolerance when "
            "stacked).",
        ),
    ] = None,
    stack: StackOpt = None,
    shared_model: SharedModelOpt = False,
    set_: FieldSetOpt = None,
    config: ConfigOpt = None,
    *,
    common: Common,
) -> None:
    """Train DOMAIN (or COMBO / MOPO) offline; evaluate in the true env every epoch.

    The score is the mean normalised score of the last 5 evaluations (never the best); the
    learning curve is written beside eval.jsonl.

    \b
    Examples:
      domain-pipe train-policy --env toy
      domain-pipe train-policy --dataset hopper-medium-replay-v2 --profile smoke
      domain-pipe train-policy --dataset ~/data/mydata.hdf5 --env hopper --algo combo
      domain-pipe train-policy --env toy --algo combo --seeds 0-4
      domain-pipe train-policy --env toy --set method.disc_normalize=true
    """
    if dataset is None and env is None:
        raise UserError("give --dataset or --env")
    if seeds is not None and seed is not None:
        raise UserError("give --seed or --seeds, not both")
    seed_list = parse_seeds(seeds, "--seeds") if seeds is not None else [seed]
    seed_option = "--seeds" if seeds is not None else "--seed"
    spec = dataset or ("toy" if env == "toy" else f"{env}-medium-v2")
    if algo == "bc":
        refuse_for_bc(
            {
                "--lambda": lam,
                "--rollout-length": rollout_length,
                "--omega": omega,
                "--omega-at": omega_at,
                "--penalty-states": penalty_states,
                "--backup": backup,
                "--td-weight": td_weight,
                "--compile/--eager": compile_update,
                "--precision": precision,
                "--model": model,
                "--stack": stack,
                "--shared-model": shared_model or None,
            }
        )
        train_bc(common, spec, env, steps, seed_list, seed_option, set_, config)
        return
    pipeline, prof = common.open()
    options = with_fields(
        {
            "method.algo": ("--algo", algo),
            "method.cql_lambda": ("--lambda", lam),
            "method.rollout_length": ("--rollout-length", rollout_length),
            "method.omega": ("--omega", omega),
            "method.omega_at": ("--omega-at", omega_at),
            "method.penalty_states": ("--penalty-states", penalty_states),
            "method.sac.backup_entropy": ("--backup", _backup_entropy(backup)),
            "method.td_weight": ("--td-weight", td_weight),
            "method.total_steps": ("--steps", steps),
            "compile": ("--compile", compile_update),
            "precision": ("--precision", precision),
        },
        field_options(set_, config),
    )
    fitted = model and workflows.stored_artifact(pipeline, "fit-model", "--model", model)
    # each seed planned as its own --seed command would be (the same key), on one upstream
    givens = [Given(with_fields({"seed": (seed_option, s)}, options)) for s in seed_list]
    with givens[0].named():
        plan = workflows.plan_many_on_model(
            pipeline,
            "train-policy",
            spec,
            prof,
            [g.values for g in givens],
            env=env,
            model=fitted,
            model_per_seed=not shared_model,
        )
    if not common.dry_run:
        ui.err_console.print(describe_training(plan, spec), markup=False, highlight=False)
        if stack and len(seed_list) > 1 and not (shared_model or fitted):
            ui.err_console.print(
                "note: --stack: each seed reads its own model, so the seeds train one after "
                "another (--shared-model puts them on one model, where they can stack)",
                markup=False,
                highlight=False,
            )
    refs = [fitted] if fitted else None
    if len(seed_list) == 1:
        outcome = build_one(common, pipeline, "train-policy", prof, plan, refs)
        if outcome is not None and not common.json_out:
            print_final_score(outcome.ref.manifest["metrics"], outcome.ref.manifest.get("dataset"))
        return
    outcomes = build(common, pipeline, "train-policy", prof, plan, refs, stack)
    if outcomes is not None:
        print_seed_runs(outcomes[-len(seed_list) :], seed_list, common.json_out)


BC_STAGE = "train-bc"  # what train-policy --algo bc plans (docs/design.md §5.6)


def refuse_for_bc(given: dict[str, object]) -> None:
    """UserError (exit 2, one line) naming the first option given that BC has no use for."""
    for option, value in given.items():
        if value is not None:
            raise UserError(
                f"{option} has no meaning for --algo bc (behaviour cloning: no critic, "
                "penalty or model); it takes --steps, --seed(s) and --set method.* only"
            )


def train_bc(
    common: Common,
    spec: str,
    env: str | None,
    steps: int | None,
    seed_list: list,
    seed_option: str,
    set_: list[str] | None,
    config: Path | None,
) -> None:
    """train-policy --algo bc: the train-bc stage on the dataset, one artifact per seed (each
    the graph's ``ref-bc-*`` node's key where the data and params are the same)."""
    pipeline, prof = common.open()
    options = with_fields({"method.total_steps": ("--steps", steps)}, field_options(set_, config))
    givens = [Given(with_fields({"seed": (seed_option, s)}, options)) for s in seed_list]
    with givens[0].named():
        plan = workflows.plan_many_on_dataset(
            pipeline, BC_STAGE, spec, prof, [g.values for g in givens], env=env
        )
    if not common.dry_run:
        method, runs = plan[-1].params.method, [p for p in plan if p.stage.name == BC_STAGE]
        seeds = ",".join(str(p.params.seed) for p in runs)
        ui.err_console.print(
            f"train-policy: BC (stage {BC_STAGE}, no model) steps={method.total_steps} "
            f"seed{'s' if len(runs) > 1 else ''}={seeds} on {spec}",
            markup=False,
            highlight=False,
        )
    if len(seed_list) == 1:
        outcome = build_one(common, pipeline, "train-policy", prof, plan)
        if outcome is not None and not common.json_out:
            print_final_score(outcome.ref.manifest["metrics"], outcome.ref.manifest.get("dataset"))
        return
    outcomes = build(common, pipeline, "train-policy", prof, plan)
    if outcomes is not None:
        print_seed_runs(outcomes[-len(seed_list) :], seed_list, common.json_out)


def _backup_entropy(backup: str | None) -> bool | None:
    """--backup entropy|deterministic as SACConfig.backup_entropy (None: not given)."""
    if backup is None:
        return None
    if backup not in ("entropy", "deterministic"):
        raise UserError(f"--backup: must be one of entropy, deterministic, got {backup!r}")
    return backup == "entropy"


# a D4RL name resolved to a local Minari dataset (data/resolve.py) is scored as D4RL's data is
MINARI_CAVEAT = (
    "a local Minari dataset under a D4RL name: scored with D4RL's reference returns, which "
    "were set for D4RL's v2 data, not for this dataset"
)


def describe_training(plan: list[PlannedNode], spec: str) -> str:
    """What train-policy will run, before anything runs: the resolved λ, H, ω, budget and data."""
    method = plan[-1].params.method
    runs = [p for p in plan if p.stage.name == plan[-1].stage.name]
    seeds = "seed" + ("s " if len(runs) > 1 else "=") + ",".join(str(p.params.seed) for p in runs)
    dataset = next(p for p in plan if p.node == plan[-1].inputs["dataset"]) if plan else None
    where = f"node {dataset.node}" if dataset and dataset.stage.name != "import-dataset" else ""
    if dataset is not None and dataset.stage.name == "import-dataset":
        where = f"imported from {dataset.params.path}"
        if dataset.params.format == "minari" and dataset.params.level:  # found by a D4RL name
            where += f"; {MINARI_CAVEAT}"
    elif dataset is not None and spec != "toy" and dataset.stage.name in workflows.DATASET_STAGES:
        where = (
            f"generated by this project, node {dataset.node}: no D4RL or Minari file of that "
            "name was found, so this is not D4RL's data (docs/design.md §2.4)"
        )
    penalty = (
        f"λ={method.cql_lambda} ω={method.omega_mode} at {method.omega_at_mode}"
        f" on {method.penalty_states} states"
        + (f", {method.num_next_actions} π(·|s′) actions" if method.num_next_actions else "")
        if method.uses_critic_penalty
        else f"reward penalty c={method.mopo_penalty} (max over {method.mopo_members} members), "
        f"real ratio {method.real_ratio}"
    )
    backup = "entropy" if method.sac.backup_entropy else "deterministic"
    return (
        f"train-policy: {ALGO_NAMES[method.algo]} {penalty} H={method.rollout_length} "
        f"{backup} backup steps={method.total_steps} {precision_text(plan[-1])} "
        f"{seeds} on {spec} ({where})"
    )


def print_final_score(metrics: dict, dataset: dict | None = None) -> None:
    """train-policy's result line: the normalised score (or the return without one), with a
    caveat when the data was generated here under a D4RL name (``dataset``: the manifest's)."""
    scored = metrics["final_score"] is not None
    shown = metrics["final_score"] if scored else metrics["final_return"]
    what = "normalised score" if scored else "return"
    source, level = str((dataset or {}).get("source") or ""), (dataset or {}).get("level")
    caveat = ""
    if source.startswith("generated:") and level:
        caveat = "; on data generated by this project, not D4RL's"
    elif source.startswith("minari:") and level and scored:
        caveat = f"; {MINARI_CAVEAT}"
    print(
        f"  final {what}: {shown:.2f} ({metrics['score_of']}{caveat})" if shown is not None else ""
    )


def print_seed_runs(outcomes: list[ui.Outcome], seeds: list[int], json_out: bool) -> None:
    """train-policy --seeds: each seed's key and final score, then their mean ± the sample
    std (ddof 1: a spread over seeds estimates the population's; none for one seed)."""
    if json_out:
        ui.emit_json({"runs": [{"seed": s, **o.as_json()} for s, o in zip(seeds, outcomes)]})
        return
    finals = []
    for s, o in zip(seeds, outcomes):
        final = headline(o.ref.manifest["metrics"])
        scored = o.ref.manifest["metrics"]["final_score"] is not None
        finals.append(final)
        what = "reused cached artifact" if o.cached else "built"
        shown = "n/a" if final is None else f"{final:.2f}"
        print(f"seed {s}: {o.ref.stage} {o.ref.key} ({what})  final {shown}")
    if None not in finals:
        import statistics

        what = "normalised score" if scored else "return"
        n, mean = len(finals), statistics.fmean(finals)
        spread = f" ± {statistics.stdev(finals):.2f} (mean ± sample std, n − 1)" if n > 1 else ""
        print(f"  final {what} over {n} seeds: {mean:.2f}{spread}")
