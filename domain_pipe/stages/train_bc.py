"""Stage ``train-bc``: behaviour cloning on one dataset, a policy-level reference of Table 2.

A deterministic policy regressed on the dataset's actions (``agents/bc.py``) for the offline
methods' gradient steps, evaluated by their protocol: its ``final_score`` is the mean of its
last ``score_last_evals`` evaluations and ``eval.jsonl`` its learning curve, as train-policy's.
Its only input is the dataset: no dynamics model is fitted or read (docs/design.md §5.6).
``domain-pipe train-policy --algo bc`` plans this stage.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from domain_pipe.agents.bc_config import BCConfig
from domain_pipe.core.errors import UserError
from domain_pipe.data.checks import require_nonnegative
from domain_pipe.data.scores import normalized_score
from domain_pipe.stages.progress import throttled_progress
from domain_pipe.stages.summaries import metrics_of, number
from domain_pipe.store.stage import RunContext, StageResult, StageSpec

AGENT_FILE = "agent.pt"
EVAL_FILE = "eval.jsonl"
CURVE_FILE = "learning_curve.png"


@dataclass(frozen=True)
class TrainBCParams:
    method: BCConfig = field(default_factory=BCConfig)  # network, optimiser and budget
    seed: int = 0  # seeds the initialisation, the minibatches and the evaluation episodes

    def __post_init__(self) -> None:
        require_nonnegative(self, "seed")


def _describe(info: dict) -> str:
    score = info.get("normalized_score", info.get("return_mean"))
    return f"bc score {score:.1f}" if isinstance(score, float) else "bc"


def run(ctx: RunContext) -> StageResult:
    import torch

    from domain_pipe.agents.bc import train_bc
    from domain_pipe.agents.checkpoint import write_jsonl
    from domain_pipe.data.d4rl import read_d4rl
    from domain_pipe.envs.make import make_env
    from domain_pipe.report.figures import plot_learning_curve

    params: TrainBCParams = ctx.params
    method = params.method
    dataset_ref = ctx.inputs["dataset"]
    meta = dataset_ref.manifest.get("dataset") or {}
    env_name = meta.get("env")
    if not env_name:
        raise UserError("train-bc needs a dataset whose env is known")
    ctx.log(
        f"bc: MSE on the dataset's actions, {method.total_steps} steps, seed {params.seed}, "
        f"on {meta.get('source') or env_name} (no dynamics model)"
    )
    result = train_bc(
        method,
        read_d4rl(dataset_ref.file("dataset")),
        lambda: make_env(env_name),
        ctx.scratch_dir / "run",
        params.seed,
        ctx.device,
        throttled_progress(ctx.progress, _describe, 100),
        env_name=env_name,
    )
    torch.save(result.policy.state_dict(), ctx.out_dir / AGENT_FILE)
    write_jsonl(result.eval_log, ctx.out_dir / EVAL_FILE)
    outputs = {"agent": AGENT_FILE, "eval_log": EVAL_FILE}
    if any(r.get("return_mean") is not None for r in result.eval_log):
        label = f"{env_name}-{meta['level']}" if meta.get("level") else env_name
        scored = normalized_score(env_name, 0.0) is not None
        plot_learning_curve(
            result.eval_log,
            ctx.out_dir / CURVE_FILE,
            f"bc on {label}, seed {params.seed}\n{method.total_steps} steps, "
            f"{method.eval_episodes} episodes per evaluation",
            score=(lambda ret: normalized_score(env_name, ret)) if scored else None,
        )
        outputs["learning_curve"] = CURVE_FILE
    last = min(method.score_last_evals, len(result.eval_log))
    metrics = {
        "final_score": result.final_score,
        "final_return": result.final_return,
        "steps": result.steps,
        "evaluations": len(result.eval_log),
        "score_of": f"mean of the last {last} evaluations",
        "first_loss": result.losses[0] if result.losses else None,
        "final_loss": result.eval_log[-1]["bc_loss"] if result.eval_log else None,
    }
    shown = result.final_score if result.final_score is not None else result.final_return
    what = "score" if result.final_score is not None else "return"
    ctx.log(f"bc: final {what} {shown:.2f}" if shown is not None else "bc: finished")
    return StageResult(outputs=outputs, metrics=metrics, extra={"dataset": meta})


def summarise(manifest: dict) -> str:
    """``score 31.2 (last 5 evals)``, ``return 6.50 (...)`` without a normalised score, or
    ``no evaluations`` (train-policy's wording)."""
    metrics = metrics_of(manifest)
    if metrics.get("final_score") is not None:
        text = f"score {number(metrics['final_score'], '.1f')}"
    elif metrics.get("final_return") is not None:
        text = f"return {number(metrics['final_return'], '.2f')}"
    else:
        return "no evaluations" if metrics.get("evaluations") == 0 else ""
    of = str(metrics.get("score_of") or "")
    return (
        f"{text} ({of.replace('mean of the ', '').replace('evaluations', 'evals')})" if of else text
    )


STAGE = StageSpec(
    name="train-bc",
    params_type=TrainBCParams,
    inputs=("dataset",),
    run=run,
    module=__name__,
    main_params=("seed", "method.total_steps"),
    param_labels={"method.total_steps": "steps"},
    summarise=summarise,
)
