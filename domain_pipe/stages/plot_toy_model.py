"""Stage ``plot-toy-model``: paper Fig. 6(b), the fitted ensemble against the toy MDP's truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from domain_pipe.envs.toy import toy_mean, toy_std
from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class PlotToyModelParams:
    grid: int = 201  # actions evaluated over [-1, 1]
    dpi: int = 120  # resolution of the PNG


def toy_model_table(model, elites: list[int], grid: int) -> dict[str, np.ndarray]:
    """Per action at s = 0: true mean/std, the elites' mean of s' and its spread across elites
    (epistemic), and the mean predicted std (aleatoric)."""
    import torch

    a = torch.linspace(-1, 1, grid).unsqueeze(-1)  # (G, 1)
    members = torch.as_tensor(elites)
    with torch.no_grad():
        mean, logvar = model(torch.zeros_like(a), a, members)  # (K, G, 2): [s' - s, r]
    next_mean = mean[..., 0]  # (K, G), s = 0 so s' = delta
    return {
        "action": a[:, 0].numpy(),
        "true_mean": np.clip(toy_mean(a[:, 0].numpy()), -1, 1),
        "true_std": toy_std(a[:, 0].numpy()),
        "model_mean": next_mean.mean(0).numpy(),
        "model_spread": next_mean.std(0, correction=0).numpy(),
        "model_std": logvar[..., 0].mul(0.5).exp().mean(0).numpy(),
    }


def run(ctx: RunContext) -> StageResult:
    import pandas as pd

    from domain_pipe.dynamics.train import load_model
    from domain_pipe.report.toy_figures import plot_toy_model

    params: PlotToyModelParams = ctx.params
    model, elites = load_model(ctx.inputs["model"].file("model"))
    table = toy_model_table(model, elites, params.grid)
    pd.DataFrame(table).to_csv(ctx.out_dir / "fig6b.csv", index=False)
    plot_toy_model(table, len(elites), ctx.out_dir / "fig6b.png", params.dpi)
    a, spread = np.abs(table["action"]), table["model_spread"]
    inside = a < 0.2
    metrics = {
        "spread_abs_a_below_0.2": float(spread[inside].mean()),
        "spread_abs_a_above_0.8": float(spread[a > 0.8].mean()),
        "mean_abs_error_abs_a_below_0.2": float(
            np.abs(table["model_mean"] - table["true_mean"])[inside].mean()
        ),
    }
    return StageResult(outputs={"figure": "fig6b.png", "table": "fig6b.csv"}, metrics=metrics)


STAGE = StageSpec(
    name="plot-toy-model",
    params_type=PlotToyModelParams,
    inputs=("model",),
    run=run,
    module=__name__,
)
