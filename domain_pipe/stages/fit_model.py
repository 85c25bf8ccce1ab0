"""Stage ``fit-model``: the Gaussian dynamics ensemble (docs/design.md §4) on one dataset.

Resumable: the trainer's full state is checkpointed into the key's scratch area after every
epoch, and a rerun after a crash continues from the last finished epoch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from domain_pipe.core.precision import PRECISIONS
from domain_pipe.data.checks import require_choice, require_nonnegative
from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.dynamics.ensemble_config import EnsembleConfig
from domain_pipe.stages.summaries import metrics_of, number
from domain_pipe.store.stage import RunContext, StageResult, StageSpec

MODEL_FILE = "model.pt"
CURVES_FILE = "curves.jsonl"
CHECKPOINT = "trainer.pt"


@dataclass(frozen=True)
class FitModelParams:
    ensemble: EnsembleConfig = field(default_factory=EnsembleConfig)  # model and its training
    seed: int = 0  # seeds the initialisation, holdout split, bootstrap and minibatch order
    precision: str = "fp32"  # fp32 | bf16: the training steps' matmuls (core/precision.py)

    def __post_init__(self) -> None:
        require_nonnegative(self, "seed")
        require_choice(self, "precision", PRECISIONS)


def run(ctx: RunContext) -> StageResult:
    import torch

    from domain_pipe.agents.checkpoint import atomic_torch_save, write_jsonl
    from domain_pipe.dynamics.train import EnsembleTrainer, fit_ensemble, save_model

    params: FitModelParams = ctx.params
    config = params.ensemble
    dataset = ctx.inputs["dataset"]
    batch = read_d4rl(dataset.file("dataset"))
    checkpoint = ctx.scratch_dir / CHECKPOINT
    resume = torch.load(checkpoint, weights_only=True) if checkpoint.exists() else None
    if resume is not None:
        ctx.log(f"fit-model: resuming after epoch {resume['epoch']}")

    def progress(record: dict) -> None:
        limit = config.max_epochs or (
            record["epoch"] + config.patience - record["epochs_since_update"]
        )
        best = min(record["holdout_mse"])
        ctx.progress(f"fit-model holdout-mse {best:.4g}", record["epoch"], limit)

    def save(trainer: EnsembleTrainer) -> None:
        atomic_torch_save(trainer.state_dict(), checkpoint)

    result = fit_ensemble(
        batch,
        config,
        torch.Generator().manual_seed(params.seed),
        ctx.device,
        progress=progress,
        checkpoint=save,
        resume=resume,
        precision=params.precision,
    )
    save_model(
        ctx.out_dir / MODEL_FILE,
        result.model,
        result.elites,
        metadata={"holdout_mse": result.holdout_mse, "holdout_nll": result.holdout_nll},
    )
    write_jsonl(result.curves, ctx.out_dir / CURVES_FILE)
    elite_mse = sum(result.holdout_mse[i] for i in result.elites) / len(result.elites)
    metrics = {
        "elites": result.elites,
        "epochs": result.epochs,
        "stopped_early": result.stopped_early,
        "holdout_mse": result.holdout_mse,
        "holdout_nll": result.holdout_nll,
        "elite_holdout_mse": elite_mse,
        "transitions": len(batch),
    }
    ctx.log(
        f"fit-model: {result.epochs} epochs, elites {result.elites}, elite holdout MSE "
        f"{elite_mse:.4g}"
    )
    return StageResult(
        outputs={"model": MODEL_FILE, "curves": CURVES_FILE},
        metrics=metrics,
        extra={"dataset": dataset.manifest.get("dataset") or {}},
    )


def summarise(manifest: dict) -> str:
    """``elite MSE 0.0123``: the mean holdout MSE of the elites ("" when not recorded)."""
    mse = metrics_of(manifest).get("elite_holdout_mse")
    return f"elite MSE {number(mse)}" if mse is not None else ""


STAGE = StageSpec(
    name="fit-model",
    params_type=FitModelParams,
    inputs=("dataset",),
    run=run,
    module=__name__,
    main_params=("ensemble.max_epochs", "ensemble.lr", "seed"),
    param_labels={"ensemble.max_epochs": "epochs"},
    summarise=summarise,
)
