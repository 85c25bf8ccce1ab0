"""Stage ``train-policy``: DOMAIN, COMBO or MOPO on one dataset with its fitted dynamics model.

The three share every line of the engine (``agents/model_based*.py``) but the penalty: ω (kl /
kl3 / ratio / uniform, or oracle: the simulator's true error of each stored pair) for DOMAIN and
COMBO, MOPO's reward penalty. Resumable: the engine
checkpoints into the key's scratch area; a rerun after a crash continues from the last
checkpoint.

Per-algo and per-dataset defaults (``run_defaults``): COMBO's and MOPO's published settings and
each algo's H and penalty weight for the dataset input are a params layer derived from the
requested algo and that input (``input_defaults``), so a graph node and the equivalent command
plan the same key; an explicit value (profile, node params, ``--set``, a command option) wins.
"""

from __future__ import annotations

import copy
import re
import shutil
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from domain_pipe.agents.model_based_config import (
    PUBLISHED_SETTINGS,
    ModelBasedConfig,
    refuse_without_oracle,
)
from domain_pipe.core.errors import UserError
from domain_pipe.core.precision import PRECISIONS
from domain_pipe.data.checks import require_choice, require_nonnegative
from domain_pipe.data.resolve import (
    combo_hyperparameters,
    mopo_hyperparameters,
    paper_hyperparameters,
)
from domain_pipe.data.scores import normalized_score
from domain_pipe.stages.identity import dataset_identity
from domain_pipe.stages.progress import throttled_progress
from domain_pipe.stages.summaries import metrics_of, number
from domain_pipe.store.stage import RunContext, StageResult, StageSpec

if TYPE_CHECKING:
    from domain_pipe.agents.model_based_trainer import ModelBasedResult

AGENT_FILE = "agent.pt"
EVAL_FILE = "eval.jsonl"
CURVE_FILE = "learning_curve.png"
# logged diagnostics of where the penalty goes and whether ℓ sees the model's true error, kept as
# final metrics (their last evaluations; absent where a run does not log them)
PENALTY_DIAGNOSTICS = ("penalty_states_effective", "g_floor_share", "true_error_spearman")
PROBE_DIAGNOSTICS = ("true_error_spearman",)  # of those, the true-error probe's


@dataclass(frozen=True)
class TrainPolicyParams:
    method: ModelBasedConfig = field(default_factory=ModelBasedConfig)  # the algorithm and budget
    seed: int = 0  # seeds every RNG of the run
    # torch.compile each update (CUDA graphs on a GPU); equal to eager within float tolerance
    compile: bool = False
    # fp32 | bf16: the updates' matmuls in bfloat16 under autocast (weights, Adam state, losses
    # and the LSE stay fp32; core/precision.py); slower than fp32 on a CPU without AMX
    precision: str = "fp32"

    def __post_init__(self) -> None:
        require_nonnegative(self, "seed")
        require_choice(self, "precision", PRECISIONS)


def run_defaults(upstream: dict[str, tuple[str, dict]], requested: dict) -> dict:
    """The run's per-algo and per-dataset settings, filling only the fields no other layer
    names (``requested``: profile, node, command and ``--set`` values, merged):

    - ``PUBLISHED_SETTINGS`` of ``algo`` combo / mopo (the baseline as its authors ran it);
    - the dataset's H and penalty weight: the DOMAIN paper's H and λ (§5.1) for domain,
      COMBO's H and β for combo, MOPO's own H and c for mopo (``mopo_hyperparameters``: MOPO
      has no λ). None for the toy or an unknown env (MOPO: a dataset it never ran).

    Raises: UserError where ``method.omega`` is oracle and the dataset's env has no true
    dynamics (``ORACLE_ENVS``: a user's or an unknown env), before anything runs.
    """
    method = requested.get("method")
    algo = method.get("algo", "domain") if isinstance(method, dict) else "domain"
    layer = copy.deepcopy(PUBLISHED_SETTINGS.get(algo, {}))
    env, level = dataset_identity(*upstream["dataset"])
    if isinstance(method, dict) and method.get("omega") == "oracle" and algo == "domain":
        refuse_without_oracle(env)  # exit 2 at planning: no true next state, no oracle
    if env is not None and env != "toy":
        if algo == "mopo":
            mopo = mopo_hyperparameters(env, level)
            if mopo is not None:
                layer.update(zip(("rollout_length", "mopo_penalty"), mopo))
        else:
            table = combo_hyperparameters if algo == "combo" else paper_hyperparameters
            layer.update(zip(("rollout_length", "cql_lambda"), table(env, level)))
    unnamed = _unnamed(layer, method if isinstance(method, dict) else {})
    return {"method": unnamed} if unnamed else {}


def _unnamed(layer: dict, asked: dict) -> dict:
    """The entries of ``layer`` (nested) whose field ``asked`` does not name."""
    out = {}
    for name, value in layer.items():
        if isinstance(value, dict):
            inner = _unnamed(value, asked.get(name) if isinstance(asked.get(name), dict) else {})
            if inner:
                out[name] = inner
        elif name not in asked:
            out[name] = value
    return out


def trained_records(eval_log: list[dict]) -> list[dict]:
    """The evaluation records whose true-error probe measured trained discriminators: a record
    with ``probe_disc_step`` 0 measured untrained ones (the first rollout's); records without
    the field (no probe) are kept."""
    return [r for r in eval_log if r.get("probe_disc_step") != 0]


def _describe(algo: str):
    def describe(info: dict) -> str:
        score = info.get("normalized_score", info.get("return_mean"))
        return f"{algo} score {score:.1f}" if isinstance(score, float) else algo

    return describe


def run(ctx: RunContext) -> StageResult:
    """One seed: ``run_seeds`` of one run."""
    return run_seeds([ctx])[0]


def run_seeds(ctxs: list[RunContext]) -> list[StageResult]:
    """Runs that differ only in their seed, trained as one stack (``train_offline_seeds``) on
    one dataset and model; each writes its own artifact, as its lone run would."""
    from domain_pipe.agents.model_based_trainer import train_offline_seeds
    from domain_pipe.data.d4rl import read_d4rl
    from domain_pipe.dynamics.model_env import ModelEnv
    from domain_pipe.dynamics.train import load_model
    from domain_pipe.envs.make import make_env

    first = ctxs[0]
    params: TrainPolicyParams = first.params
    method = params.method
    dataset_ref, model_ref = first.inputs["dataset"], first.inputs["model"]
    meta = dataset_ref.manifest.get("dataset") or {}
    env_name = meta.get("env")
    if not env_name:
        raise UserError("train-policy needs a dataset whose env is known")
    seeds = [ctx.params.seed for ctx in ctxs]
    penalty = (  # the fields the algo's penalty reads: MOPO has no λ and no ω
        f"λ={method.cql_lambda} ω={method.omega_mode} at {method.omega_at_mode}"
        if method.uses_critic_penalty
        else f"c={method.mopo_penalty} (reward penalty)"
    )
    first.log(
        f"{method.algo}: {penalty} H={method.rollout_length} on {meta.get('source') or env_name}"
        + (f", seeds {','.join(map(str, seeds))} as one stack" if len(ctxs) > 1 else "")
    )
    for ctx in ctxs:  # readable while the run goes on (compare --plot reads published runs)
        first.log(f"seed {ctx.params.seed}: eval log, rewritten after every evaluation: "
                  f"{ctx.scratch_dir / 'run' / 'eval.jsonl'}")  # fmt: skip
    model, elites = load_model(model_ref.file("model"), first.device)
    results = train_offline_seeds(
        method,
        read_d4rl(dataset_ref.file("dataset")),
        ModelEnv(model, elites, env_name),
        lambda: make_env(env_name),
        [ctx.scratch_dir / "run" for ctx in ctxs],
        seeds,
        first.device,
        throttled_progress(first.progress, _describe(method.algo), 100),
        env_name=env_name,
        compile_update=params.compile,
        precision=params.precision,
        log=first.log,
    )
    return [_publish(ctx, result, meta, env_name) for ctx, result in zip(ctxs, results)]


def _publish(ctx: RunContext, result: ModelBasedResult, meta: dict, env_name: str) -> StageResult:
    """One seed's outputs (agent, eval log, learning curve) and metrics from its finished run."""
    from domain_pipe.agents.checkpoint import write_jsonl
    from domain_pipe.agents.model_based_trainer import final_metric
    from domain_pipe.report.figures import plot_learning_curve

    params: TrainPolicyParams = ctx.params
    method = params.method
    shutil.copyfile(result.agent_path, ctx.out_dir / AGENT_FILE)
    write_jsonl(result.eval_log, ctx.out_dir / EVAL_FILE)
    outputs = {"agent": AGENT_FILE, "eval_log": EVAL_FILE}
    # the trainer logs nothing when total_steps < eval_every, and no return without episodes
    if any(r.get("return_mean") is not None for r in result.eval_log):
        label = f"{env_name}-{meta['level']}" if meta.get("level") else env_name
        scored = normalized_score(env_name, 0.0) is not None
        plot_learning_curve(
            result.eval_log,
            ctx.out_dir / CURVE_FILE,
            f"{method.algo} on {label}, seed {params.seed}\n{method.total_steps} steps, "
            f"{method.eval_episodes} episodes per evaluation",  # two lines: long names fit
            score=(lambda ret: normalized_score(env_name, ret)) if scored else None,
        )
        outputs["learning_curve"] = CURVE_FILE
    score_of = f"mean of the last {min(method.score_last_evals, len(result.eval_log))} evaluations"
    metrics = {
        "final_score": result.final_score,
        "final_return": result.final_return,
        "steps": result.steps,
        "resumed_at": result.resumed_at,
        "evaluations": len(result.eval_log),
        "score_of": score_of,
        # where the penalty went, over the same evaluations (issue 22): of how many states
        **{
            name: final_metric(result.eval_log, name, method.score_last_evals)
            for name in PENALTY_DIAGNOSTICS
            if name not in PROBE_DIAGNOSTICS
        },
        # the probe's: over the last evaluations whose discriminators had trained (a record
        # with probe_disc_step 0 measured untrained ones; design §6.4c)
        **{
            name: final_metric(trained_records(result.eval_log), name, method.score_last_evals)
            for name in PROBE_DIAGNOSTICS
        },
        "penalty_states": method.num_penalty_states if method.uses_critic_penalty else None,
    }
    shown = result.final_score if result.final_score is not None else result.final_return
    what = "score" if result.final_score is not None else "return"
    ctx.log(
        f"{method.algo}: final {what} {shown:.2f} ({score_of})"
        if shown is not None
        else f"{method.algo}: finished"
    )
    omega_at = method.omega_at_mode if method.uses_critic_penalty else None
    return StageResult(
        outputs=outputs,
        metrics=metrics,
        # what the defaults resolved to (params keep None for "the default")
        extra={"dataset": meta, "resolved": {"omega": method.omega_mode, "omega_at": omega_at}},
    )


def resolved_omega(manifest: dict) -> dict:
    """ω and where it weighs as the run resolved them (``kl@batch``, ``uniform@state``; ``none``
    for MOPO), from the manifest's ``resolved``. A manifest from before that was recorded: ω
    resolved from its params, with the placement only where the params name it."""
    resolved = manifest.get("resolved")
    if isinstance(resolved, dict) and "omega" in resolved:
        omega, at = resolved.get("omega") or "none", resolved.get("omega_at")
        return {"method.omega": f"{omega}@{at}" if at else omega}
    method = (manifest.get("params") or {}).get("method")
    if not isinstance(method, dict):
        return {}
    try:
        config = ModelBasedConfig(algo=method.get("algo", "domain"), omega=method.get("omega"))
    except (TypeError, ValueError):  # not a valid pair today: show the params as they are
        return {}
    omega, at = config.omega_mode or "none", method.get("omega_at")
    return {"method.omega": f"{omega}@{at}" if at and config.uses_critic_penalty else omega}


def summarise(manifest: dict) -> str:
    """``score 72.3 (last 5 evals)``, ``return 6.50 (...)`` without a normalised score, or
    ``no evaluations``; then ``, penalty on 7.0/128 states`` where the run measured it."""
    metrics = metrics_of(manifest)
    if metrics.get("final_score") is not None:
        text = f"score {number(metrics['final_score'], '.1f')}"
    elif metrics.get("final_return") is not None:
        text = f"return {number(metrics['final_return'], '.2f')}"
    else:
        return "no evaluations" if metrics.get("evaluations") == 0 else ""
    of = str(metrics.get("score_of") or "")
    last = re.search(r"last (\d+)", of)
    text = f"{text} (last {last.group(1)} evals)" if last else (f"{text} ({of})" if of else text)
    reached, states = metrics.get("penalty_states_effective"), metrics.get("penalty_states")
    if isinstance(reached, (int, float)) and states:
        text += f", penalty on {number(reached, '.1f')}/{states} states"
    return text


STAGE = StageSpec(
    name="train-policy",
    params_type=TrainPolicyParams,
    inputs=("dataset", "model"),
    run=run,
    module=__name__,
    input_defaults=run_defaults,
    main_params=(
        "method.algo",
        "method.cql_lambda",
        "method.rollout_length",
        "method.omega",
        "seed",
        "method.total_steps",
    ),
    param_labels={
        "method.cql_lambda": "λ",
        "method.rollout_length": "H",
        "method.omega": "ω",
        "method.total_steps": "steps",
    },
    resolved_params=resolved_omega,
    summarise=summarise,
    stack_param="seed",
    run_stacked=run_seeds,
)
