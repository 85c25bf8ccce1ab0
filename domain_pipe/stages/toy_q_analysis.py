"""Stage ``toy-q-analysis``: paper Fig. 6(c, d) and the paper's two toy claims as numbers.

(c) the error of model data: DOMAIN (first seed) rolls out in the learned model from the
offline states; each model transition's error is |ŝ' − clip(μ(a), −1, 1)| against the true
mean of Table 4.
(d) Q(0, a) over a ∈ [−1, 1] (min of the twin critics), mean ± std over seeds, per algorithm.
Claims (paper Theorem 2 and Fig. 6d): DOMAIN's mean Q(0, a) over the accurate in-distribution
actions exceeds COMBO's (less conservative), and argmax_a Q(0, a) ≈ 0, inside the behaviour
region. They are measured and recorded, whichever way they come out.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from domain_pipe.data.checks import require_nonnegative, require_positive
from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.envs.toy import toy_mean
from domain_pipe.stages.plot_toy_model import toy_model_table
from domain_pipe.store.stage import RunContext, StageResult, StageSpec

if TYPE_CHECKING:  # torch: imported where the analysis runs
    import torch


@dataclass(frozen=True)
class ToyQAnalysisParams:
    grid: int = 201  # actions over [-1, 1] where Q(0, a) is evaluated
    behaviour_halfwidth: float = 0.35  # |a| below this is in-distribution (behaviour std)
    accurate_error: float = 0.05  # |model mean − true mean| at s=0 below this is "accurate"
    rollout_length: int = 5  # H of the model rollouts shown in (c)
    seed: int = 0  # seeds the model rollouts of (c)

    def __post_init__(self) -> None:
        require_positive(self, "grid", "behaviour_halfwidth", "accurate_error", "rollout_length")
        require_nonnegative(self, "seed")


def _q_curves(ctx: RunContext, grid: torch.Tensor) -> dict[str, list[np.ndarray]]:
    """{algo: [Q(0, a) over the grid, one array per seed]} from the ``policy_*`` inputs."""
    import torch

    from domain_pipe.agents.model_based import ModelBasedAgent

    curves: dict[str, list[np.ndarray]] = {}
    for name in sorted(n for n in ctx.inputs if n.startswith("policy_")):
        agent = ModelBasedAgent.load(ctx.inputs[name].file("agent"))
        with torch.no_grad():
            q = agent.critic(torch.zeros_like(grid), grid).min(dim=0).values  # (G,)
        curves.setdefault(agent.config.algo, []).append(q.numpy())
    return curves


def _budget(ctx: RunContext) -> str:
    """``3000 steps`` (or ``1000/3000 steps``): the training budgets of the ``policy_*`` inputs."""
    steps = {
        str(ref.manifest["params"]["method"].get("total_steps"))
        for name, ref in ctx.inputs.items()
        if name.startswith("policy_")
    }
    return f"{'/'.join(sorted(steps))} steps"


def _claims(curves: dict, a: np.ndarray, accurate: np.ndarray, halfwidth: float) -> dict:
    out: dict = {"accurate_in_distribution_actions": int(accurate.sum())}
    for algo, qs in curves.items():
        means = [float(q[accurate].mean()) for q in qs]
        argmaxes = [float(a[int(np.argmax(q))]) for q in qs]
        out[algo] = {
            "mean_q_accurate_in_distribution": means,
            "mean_q_accurate_in_distribution_mean": float(np.mean(means)),
            # a sample std over seeds (none for one seed)
            "mean_q_accurate_in_distribution_std": (
                float(np.std(means, ddof=1)) if len(means) > 1 else None
            ),
            "argmax_a": argmaxes,
            "argmax_a_mean": float(np.mean(argmaxes)),
            "argmax_inside_behaviour_region": [abs(x) < halfwidth for x in argmaxes],
        }
    if "domain" in curves and "combo" in curves:
        out["domain_less_conservative"] = (
            out["domain"]["mean_q_accurate_in_distribution_mean"]
            > out["combo"]["mean_q_accurate_in_distribution_mean"]
        )
    return out


def _model_data(ctx: RunContext, params: ToyQAnalysisParams) -> dict[str, np.ndarray]:
    """DOMAIN's (first seed) model rollouts from the offline states and their true error."""
    import torch

    from domain_pipe.agents.model_based import ModelBasedAgent
    from domain_pipe.dynamics.model_env import ModelEnv
    from domain_pipe.dynamics.train import load_model

    names = sorted(n for n in ctx.inputs if n.startswith("policy_"))
    first = next((n for n in names if n.startswith("policy_domain")), names[0])
    agent = ModelBasedAgent.load(ctx.inputs[first].file("agent"))
    model, elites = load_model(ctx.inputs["model"].file("model"))
    start = torch.as_tensor(read_d4rl(ctx.inputs["dataset"].file("dataset")).observations)
    generator = torch.Generator().manual_seed(params.seed)
    roll = ModelEnv(model, elites, "toy").rollout(
        agent.rollout_policy(generator), start, params.rollout_length, generator
    )
    alive = roll["alive"].reshape(-1).numpy()
    a = roll["actions"].reshape(-1).numpy()[alive]
    s_next = roll["next_observations"].reshape(-1).numpy()[alive]
    return {
        "action": a,
        "next_state": s_next,
        "error": np.abs(s_next - np.clip(toy_mean(a), -1, 1)),
    }


def run(ctx: RunContext) -> StageResult:
    import pandas as pd
    import torch

    from domain_pipe.dynamics.train import load_model
    from domain_pipe.report.toy_figures import plot_model_data_error, plot_toy_q

    params: ToyQAnalysisParams = ctx.params
    grid = torch.linspace(-1, 1, params.grid).unsqueeze(-1)  # (G, 1)
    a = grid[:, 0].numpy()
    model, elites = load_model(ctx.inputs["model"].file("model"))
    table = toy_model_table(model, elites, params.grid)
    accurate = (np.abs(a) < params.behaviour_halfwidth) & (
        np.abs(table["model_mean"] - table["true_mean"]) < params.accurate_error
    )
    curves = _q_curves(ctx, grid)
    claims = _claims(curves, a, accurate, params.behaviour_halfwidth)
    data = _model_data(ctx, params)
    pd.DataFrame(
        {
            "action": a,
            **{f"q_{algo}_seed{i}": q for algo, qs in curves.items() for i, q in enumerate(qs)},
        }
    ).to_csv(ctx.out_dir / "fig6d.csv", index=False)
    pd.DataFrame(data).to_csv(ctx.out_dir / "fig6c.csv", index=False)
    plot_toy_q(a, curves, params.behaviour_halfwidth, _budget(ctx), ctx.out_dir / "fig6d.png")
    plot_model_data_error(
        data, params.behaviour_halfwidth, params.rollout_length, ctx.out_dir / "fig6c.png"
    )
    inside = np.abs(data["action"]) < params.behaviour_halfwidth
    claims["model_data_error_inside_mean"] = (
        float(data["error"][inside].mean()) if inside.any() else None
    )
    claims["model_data_error_outside_mean"] = (
        float(data["error"][~inside].mean()) if (~inside).any() else None
    )
    (ctx.out_dir / "claims.json").write_text(json.dumps(claims, indent=2))
    return StageResult(
        outputs={
            "fig6c": "fig6c.png",
            "fig6d": "fig6d.png",
            "claims": "claims.json",
            "q_table": "fig6d.csv",
            "model_data": "fig6c.csv",
        },
        metrics=claims,
    )


STAGE = StageSpec(
    name="toy-q-analysis",
    params_type=ToyQAnalysisParams,
    inputs=("dataset", "model", "policy_*"),
    run=run,
    module=__name__,
)
