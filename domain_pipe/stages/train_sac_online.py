"""Stage ``train-sac-online``: the online SAC run whose snapshots every MuJoCo dataset level uses.

D4RL's recipe (SPEC §4.4): one SAC run per env; ``expert`` is its final policy, ``medium`` an
early-stopped snapshot at about a third of the expert's return, ``medium-replay`` its replay
buffer until that snapshot. The run checkpoints into the key's scratch area, so an interrupted
``make-dataset`` resumes it.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, replace

import numpy as np

from domain_pipe.agents.checkpoint import write_jsonl
from domain_pipe.agents.online import OnlineSACConfig, online_sac_defaults, train_online
from domain_pipe.data.checks import require_choice, require_positive
from domain_pipe.data.d4rl import write_d4rl
from domain_pipe.data.scores import normalized_score
from domain_pipe.envs.make import ENV_IDS
from domain_pipe.store.stage import RunContext, StageResult, StageSpec

REPLAY_FILE = "replay.hdf5"
EVAL_FILE = "eval.jsonl"
SUMMARY_FILE = "snapshots.json"
MEDIUM_FRACTION = 1 / 3  # medium = earliest snapshot reaching this share of the expert's return
EXPERT_EVALS = 3  # the expert return is the mean of the last evaluations


@dataclass(frozen=True)
class TrainSACOnlineParams:
    env: str = "hopper"  # hopper | halfcheetah | walker2d
    total_steps: int = 1_000_000  # environment steps (D4RL: 1M)
    start_steps: int = 10_000  # uniform-random steps before learning starts
    eval_every: int = 5_000  # steps between evaluations; a snapshot is saved at each
    eval_episodes: int = 10  # deterministic episodes per evaluation
    hidden: int = 256  # width of the two hidden layers of actor and critics
    checkpoint_every: int = 10_000  # steps between resume checkpoints (at episode ends)
    seed: int = 0  # seeds every RNG of the run

    def __post_init__(self) -> None:
        require_choice(self, "env", tuple(ENV_IDS))
        require_positive(self, "total_steps", "eval_every", "eval_episodes", "hidden",
                         "checkpoint_every")


def online_config(params: TrainSACOnlineParams, device: str) -> OnlineSACConfig:
    """The trainer's config for these stage parameters (snapshots at every evaluation)."""
    sac = replace(online_sac_defaults(), actor_hidden=(params.hidden,) * 2,
                  critic_hidden=(params.hidden,) * 2)
    snapshots = tuple(range(params.eval_every, params.total_steps + 1, params.eval_every))
    return OnlineSACConfig(env=params.env, total_steps=params.total_steps,
                           start_steps=params.start_steps, eval_every=params.eval_every,
                           eval_episodes=params.eval_episodes, snapshot_steps=snapshots,
                           checkpoint_every=params.checkpoint_every, seed=params.seed,
                           device=device, sac=sac)


def choose_medium(eval_log: list[dict], snapshot_steps: list[int]) -> tuple[int, float, float]:
    """(medium step, its eval return, expert return): the earliest snapshot whose evaluation
    reaches MEDIUM_FRACTION of the expert return (mean of the last EXPERT_EVALS evaluations)."""
    returns = {int(r["step"]): float(r["return_mean"]) for r in eval_log}
    expert = float(np.mean([r["return_mean"] for r in eval_log[-EXPERT_EVALS:]]))
    candidates = [s for s in sorted(snapshot_steps) if s in returns]
    for step in candidates:
        if returns[step] >= MEDIUM_FRACTION * expert:
            return step, returns[step], expert
    return candidates[-1], returns[candidates[-1]], expert


def run(ctx: RunContext) -> StageResult:
    params: TrainSACOnlineParams = ctx.params
    config = online_config(params, ctx.device)
    last = [0]

    def progress(step: int, total: int, info: dict) -> None:
        if step - last[0] >= 250 or step == total:
            last[0] = step
            score = info.get("eval_return")
            tail = f" eval {score:.0f}" if score is not None else ""
            ctx.progress(f"sac-{params.env}{tail}", step, total)

    result = train_online(config, ctx.scratch_dir / "sac", progress)
    medium_step, medium_return, expert_return = choose_medium(result.eval_log, list(result.snapshots))
    for step, path in result.snapshots.items():
        shutil.copyfile(path, ctx.out_dir / f"actor_{step}.pt")
    write_d4rl(ctx.out_dir / REPLAY_FILE, result.replay.to_transition_batch(source="replay"),
               metadata={"env": params.env})
    write_jsonl(result.eval_log, ctx.out_dir / EVAL_FILE)
    summary = {"medium_step": medium_step, "expert_step": result.steps,
               "replay_counts": {str(s): c for s, c in result.replay_counts.items()},
               "snapshots": {str(s): f"actor_{s}.pt" for s in result.snapshots}}
    (ctx.out_dir / SUMMARY_FILE).write_text(json.dumps(summary, indent=2))
    metrics = {"medium_step": medium_step, "medium_eval_return": medium_return,
               "expert_eval_return": expert_return,
               "medium_eval_score": normalized_score(params.env, medium_return),
               "expert_eval_score": normalized_score(params.env, expert_return)}
    ctx.log(f"sac {params.env}: expert eval return {expert_return:.1f}, medium = step "
            f"{medium_step} (eval return {medium_return:.1f})")
    return StageResult(outputs={"replay": REPLAY_FILE, "eval_log": EVAL_FILE,
                                "snapshots": SUMMARY_FILE}, metrics=metrics)


STAGE = StageSpec(name="train-sac-online", params_type=TrainSACOnlineParams, inputs=(),
                  run=run, module=__name__)
