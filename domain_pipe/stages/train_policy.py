"""Stage ``train-policy``: DOMAIN, COMBO or MOPO on one dataset with its fitted dynamics model.

The three share every line of the engine (``agents/model_based.py``) but where SPEC §6 says:
ω (kl / ratio / uniform = COMBO) and MOPO's reward penalty. Resumable: the engine checkpoints
into the key's scratch area; a rerun after a crash continues from the last checkpoint.
"""

from __future__ import annotations

import shutil
from dataclasses import replace

from domain_pipe.agents.checkpoint import write_jsonl
from domain_pipe.agents.model_based import ModelBasedConfig, train_offline
from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.dynamics.model_env import ModelEnv
from domain_pipe.dynamics.train import load_model
from domain_pipe.envs.make import make_env
from domain_pipe.errors import UserError
from domain_pipe.store.stage import RunContext, StageResult, StageSpec

AGENT_FILE = "agent.pt"
EVAL_FILE = "eval.jsonl"


def run(ctx: RunContext) -> StageResult:
    params: ModelBasedConfig = ctx.params
    config = replace(params, device=ctx.device)  # the device is not part of the key
    dataset_ref, model_ref = ctx.inputs["dataset"], ctx.inputs["model"]
    meta = dataset_ref.manifest.get("dataset") or {}
    env_name = meta.get("env")
    if not env_name:
        raise UserError("train-policy needs a dataset whose env is known")
    model, elites = load_model(model_ref.file("model"), ctx.device)
    last = [0]

    def progress(step: int, total: int, info: dict) -> None:
        if step - last[0] >= 100 or step == total:
            last[0] = step
            score = info.get("normalized_score", info.get("return_mean"))
            tail = f" score {score:.1f}" if isinstance(score, float) else ""
            ctx.progress(f"{params.algo}{tail}", step, total)

    result = train_offline(config, read_d4rl(dataset_ref.file("dataset")),
                           ModelEnv(model, elites, env_name), lambda: make_env(env_name),
                           ctx.scratch_dir / "run", progress, env_name=env_name)
    shutil.copyfile(result.agent_path, ctx.out_dir / AGENT_FILE)
    write_jsonl(result.eval_log, ctx.out_dir / EVAL_FILE)
    metrics = {"final_score": result.final_score, "final_return": result.final_return,
               "steps": result.steps, "evaluations": len(result.eval_log),
               "score_of": f"mean of the last {params.score_last_evals} evaluations"}
    shown = result.final_score if result.final_score is not None else result.final_return
    ctx.log(f"{params.algo}: final {'score' if result.final_score is not None else 'return'} "
            f"{shown:.2f} (mean of the last {params.score_last_evals} evaluations)"
            if shown is not None else f"{params.algo}: finished")
    return StageResult(outputs={"agent": AGENT_FILE, "eval_log": EVAL_FILE}, metrics=metrics,
                       extra={"dataset": meta})


STAGE = StageSpec(name="train-policy", params_type=ModelBasedConfig, inputs=("dataset", "model"),
                  run=run, module=__name__)
