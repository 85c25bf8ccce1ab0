"""Stage ``fit-model``: the Gaussian dynamics ensemble of SPEC §5 on one dataset artifact.

Resumable: the trainer's full state is checkpointed into the key's scratch area after every
epoch, and a rerun after a crash continues from the last finished epoch.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from domain_pipe.agents.checkpoint import atomic_torch_save, write_jsonl
from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.dynamics.ensemble import EnsembleConfig
from domain_pipe.dynamics.train import EnsembleTrainer, save_model
from domain_pipe.store.stage import RunContext, StageResult, StageSpec

MODEL_FILE = "model.pt"
CURVES_FILE = "curves.jsonl"
CHECKPOINT = "trainer.pt"


@dataclass(frozen=True)
class FitModelParams(EnsembleConfig):
    seed: int = 0  # seeds the initialisation, holdout split, bootstrap and minibatch order


def ensemble_config(params: FitModelParams) -> EnsembleConfig:
    """The EnsembleConfig part of the stage parameters."""
    names = {f.name for f in fields(EnsembleConfig)}
    return EnsembleConfig(**{k: getattr(params, k) for k in names})


def run(ctx: RunContext) -> StageResult:
    params: FitModelParams = ctx.params
    dataset = ctx.inputs["dataset"]
    batch = read_d4rl(dataset.file("dataset"))
    trainer = EnsembleTrainer(batch, ensemble_config(params), torch.Generator().manual_seed(params.seed),
                              ctx.device)
    if (ctx.scratch_dir / CHECKPOINT).exists():
        trainer.load_state_dict(torch.load(ctx.scratch_dir / CHECKPOINT, weights_only=True))
        ctx.log(f"fit-model: resuming after epoch {trainer.epoch}")
    while not trainer.done:
        record = trainer.step_epoch()
        best = min(record["holdout_mse"])
        limit = params.max_epochs or record["epoch"] + params.patience - record["epochs_since_update"]
        ctx.progress(f"fit-model holdout-mse {best:.4g}", record["epoch"], limit)
        atomic_torch_save(trainer.state_dict(), ctx.scratch_dir / CHECKPOINT)
    result = trainer.finish()
    save_model(ctx.out_dir / MODEL_FILE, result.model, result.elites,
               metadata={"holdout_mse": result.holdout_mse, "holdout_nll": result.holdout_nll})
    write_jsonl(result.curves, ctx.out_dir / CURVES_FILE)
    meta = dataset.manifest.get("dataset") or {}
    metrics = {"elites": result.elites, "epochs": result.epochs, "stopped_early": result.stopped_early,
               "holdout_mse": result.holdout_mse, "holdout_nll": result.holdout_nll,
               "elite_holdout_mse": sum(result.holdout_mse[i] for i in result.elites) / len(result.elites),
               "transitions": len(batch)}
    ctx.log(f"fit-model: {result.epochs} epochs, elites {result.elites}, elite holdout MSE "
            f"{metrics['elite_holdout_mse']:.4g}")
    return StageResult(outputs={"model": MODEL_FILE, "curves": CURVES_FILE}, metrics=metrics,
                       extra={"dataset": meta})


STAGE = StageSpec(name="fit-model", params_type=FitModelParams, inputs=("dataset",), run=run,
                  module=__name__)
