"""Stage ``train-sac-online``: the online SAC run whose snapshots every MuJoCo dataset level uses.

D4RL's recipe (docs/design.md §2.4): one SAC run per env, trained until its level (the mean
return of its last evaluations) reaches ``online.target_score`` (or, with ``online.target_level``
"medium", D4RL's medium level for the env) or the ``online.total_steps`` cap; ``expert`` is its
final policy, ``medium`` an early-stopped snapshot at about a third of the expert's return (or
the first to reach the medium level), ``medium-replay`` its replay buffer until that snapshot.
The run checkpoints into the key's scratch area, so an interrupted ``make-dataset`` resumes it.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field

from domain_pipe.agents.online_config import OnlineSACConfig, run_level, target_score_of
from domain_pipe.core.precision import PRECISIONS
from domain_pipe.data.checks import require_choice, require_nonnegative
from domain_pipe.data.d4rl import write_d4rl
from domain_pipe.data.scores import normalized_score, score_return
from domain_pipe.envs.registry import MUJOCO_ENVS
from domain_pipe.stages.progress import throttled_progress
from domain_pipe.stages.summaries import metrics_of, number
from domain_pipe.store.stage import RunContext, StageResult, StageSpec

REPLAY_FILE = "replay.hdf5"
EVAL_FILE = "eval.jsonl"
SUMMARY_FILE = "snapshots.json"
MEDIUM_FRACTION = 1 / 3  # medium = earliest snapshot reaching this share of the expert's return


def d4rl_online_config() -> OnlineSACConfig:
    """D4RL's data recipe: the actor is saved at every evaluation, so levels can pick one."""
    return OnlineSACConfig(snapshot_at_evals=True)


@dataclass(frozen=True)
class TrainSACOnlineParams:
    env: str = "hopper"  # hopper | halfcheetah | walker2d
    online: OnlineSACConfig = field(default_factory=d4rl_online_config)  # budget, schedule, SAC
    seed: int = 0  # seeds every RNG of the run
    precision: str = "fp32"  # fp32 | bf16: the SAC updates' matmuls (core/precision.py)

    def __post_init__(self) -> None:
        require_choice(self, "env", MUJOCO_ENVS)
        require_nonnegative(self, "seed")
        require_choice(self, "precision", PRECISIONS)


def choose_medium(
    eval_log: list[dict],
    snapshot_steps: list[int],
    level_evals: int,
    medium_return: float | None = None,
) -> tuple[int, float, float]:
    """(medium step, its eval return, expert return): the earliest snapshot whose evaluation
    reaches ``medium_return`` when given (D4RL's medium level), else MEDIUM_FRACTION of the
    expert return (the run's final level: the mean of its last ``level_evals`` evaluations);
    the last snapshot if none does."""
    returns = {int(r["step"]): float(r["return_mean"]) for r in eval_log}
    expert = run_level(eval_log, level_evals)
    threshold = MEDIUM_FRACTION * expert if medium_return is None else medium_return
    candidates = [s for s in sorted(snapshot_steps) if s in returns]
    for step in candidates:
        if returns[step] >= threshold:
            return step, returns[step], expert
    return candidates[-1], returns[candidates[-1]], expert


def _describe(env: str):
    def describe(info: dict) -> str:
        score = info.get("eval_return")
        return f"sac-{env} eval {score:.0f}" if score is not None else f"sac-{env}"

    return describe


def run(ctx: RunContext) -> StageResult:
    from domain_pipe.agents.checkpoint import write_jsonl
    from domain_pipe.agents.online import train_online

    params: TrainSACOnlineParams = ctx.params
    result = train_online(
        params.online,
        params.env,
        ctx.scratch_dir / "sac",
        params.seed,
        ctx.device,
        throttled_progress(ctx.progress, _describe(params.env), 250),
        precision=params.precision,
    )
    target = target_score_of(params.online, params.env)
    at_medium = params.online.target_level == "medium"  # medium: the snapshot at that level
    medium_step, medium_return, expert_return = choose_medium(
        result.eval_log,
        list(result.snapshots),
        params.online.level_evals,
        score_return(params.env, target) if at_medium else None,
    )
    for step, path in result.snapshots.items():
        shutil.copyfile(path, ctx.out_dir / f"actor_{step}.pt")
    write_d4rl(
        ctx.out_dir / REPLAY_FILE,
        result.replay.to_transition_batch(source="replay"),
        metadata={"env": params.env},
    )
    write_jsonl(result.eval_log, ctx.out_dir / EVAL_FILE)
    summary = {
        "medium_step": medium_step,
        "expert_step": result.steps,
        "replay_counts": {str(s): c for s, c in result.replay_counts.items()},
        "snapshots": {str(s): f"actor_{s}.pt" for s in result.snapshots},
    }
    (ctx.out_dir / SUMMARY_FILE).write_text(json.dumps(summary, indent=2))
    expert_score = normalized_score(params.env, expert_return)
    metrics = {
        "sac_steps": result.steps,
        "step_cap": params.online.total_steps,
        "target_score": target,
        "target_level": params.online.target_level,
        "target_reached": None if target is None else bool(expert_score >= target),
        "medium_step": medium_step,
        "medium_eval_return": medium_return,
        "expert_eval_return": expert_return,
        "medium_eval_score": normalized_score(params.env, medium_return),
        "expert_eval_score": expert_score,
    }
    ctx.log(
        f"sac {params.env}: {reached_text(metrics)}; medium = step {medium_step} "
        f"(eval return {medium_return:.1f})"
    )
    return StageResult(
        outputs={"replay": REPLAY_FILE, "eval_log": EVAL_FILE, "snapshots": SUMMARY_FILE},
        metrics=metrics,
    )


def reached_text(metrics: dict) -> str:
    """``expert return 3110.5 (score 95.6) after 312000 of 400000 steps, target 93 reached``:
    the level the run ended at, its steps and cap, and whether it met its target (a run to the
    medium level: ``final return ..., target 40 (D4RL's medium level) reached``)."""
    medium = metrics.get("target_level") == "medium"
    text = (
        f"{'final' if medium else 'expert'} return {number(metrics['expert_eval_return'], '.1f')}"
    )
    if metrics.get("expert_eval_score") is not None:
        text += f" (score {number(metrics['expert_eval_score'], '.1f')})"
    if metrics.get("sac_steps") is not None:  # manifests made before the target existed lack it
        text += f" after {metrics['sac_steps']} of {metrics['step_cap']} steps"
    if metrics.get("target_score") is not None:
        verdict = "reached" if metrics["target_reached"] else "not reached (the cap ended it)"
        level = " (D4RL's medium level)" if medium else ""
        text += f", target {number(metrics['target_score'], 'g')}{level} {verdict}"
    return text


def summarise(manifest: dict) -> str:
    """The final policy's evaluation (``reached_text``), as ``status`` and ``list`` show it."""
    metrics = metrics_of(manifest)
    return "" if metrics.get("expert_eval_return") is None else reached_text(metrics)


STAGE = StageSpec(
    name="train-sac-online",
    params_type=TrainSACOnlineParams,
    inputs=(),
    run=run,
    module=__name__,
    main_params=("env", "online.total_steps", "seed"),
    param_labels={"online.total_steps": "steps"},
    summarise=summarise,
)
