"""Stage ``eval-model-error``: cumulative model error vs the true simulator (paper Fig. 4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from domain_pipe.core.errors import UserError
from domain_pipe.data.checks import (
    ParamError,
    require_choice,
    require_nonnegative,
    require_positive,
)
from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.stages.summaries import metrics_of, number
from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class EvalModelErrorParams:
    horizons: tuple[int, ...] = (1, 3, 5, 7)  # rollout lengths H reported (Fig. 4)
    starts: int = 200  # initial states from env.reset()
    # bc (cloned from the dataset) | random (uniform) | agent (the `policy` input)
    policy: str = "bc"
    bc_steps: int = 3000  # Adam steps of behaviour cloning
    seed: int = 0  # seeds resets, BC and the model's sampling

    def __post_init__(self) -> None:
        require_choice(self, "policy", ("bc", "random", "agent"))
        require_positive(self, "starts", "bc_steps")
        require_nonnegative(self, "seed")
        if not self.horizons or any(h < 1 for h in self.horizons):
            raise ParamError("horizons", f"must be one or more values >= 1, got {self.horizons}")


def _policy(params: EvalModelErrorParams, ctx: RunContext, act_dim: int):
    """obs -> action for the true rollouts: a trained agent (deterministic, as evaluated), random
    actions, or behaviour cloning of the dataset."""
    import torch

    from domain_pipe.agents.model_based import ModelBasedAgent
    from domain_pipe.probes.bc import fit_bc

    if ("policy" in ctx.inputs) != (params.policy == "agent"):
        raise UserError("eval-model-error: policy 'agent' and a policy input go together")
    if params.policy == "agent":
        agent = ModelBasedAgent.load(ctx.inputs["policy"].file("agent"), ctx.device)
        return lambda obs: agent.act(obs, deterministic=True)
    generator = torch.Generator().manual_seed(params.seed)
    if params.policy == "random":
        rng = np.random.default_rng(params.seed)
        return lambda obs: rng.uniform(-1.0, 1.0, act_dim)
    bc = fit_bc(read_d4rl(ctx.inputs["dataset"].file("dataset")), params.bc_steps, generator)
    return lambda obs: bc(torch.as_tensor(obs, dtype=torch.float32)[None])[0].detach().numpy()


def run(ctx: RunContext) -> StageResult:
    import pandas as pd
    import torch

    from domain_pipe.dynamics.model_env import ModelEnv
    from domain_pipe.dynamics.model_error import cumulative_errors, error_table, true_rollouts
    from domain_pipe.dynamics.train import load_model
    from domain_pipe.envs.make import make_env
    from domain_pipe.report.figures import plot_model_error

    params: EvalModelErrorParams = ctx.params
    meta = ctx.inputs["dataset"].manifest.get("dataset") or {}
    env_name = meta.get("env")
    if not env_name:
        raise UserError("eval-model-error needs a dataset whose env is known (use --env on import)")
    env = make_env(env_name)
    model, elites = load_model(ctx.inputs["model"].file("model"), ctx.device)
    seeds = [int(s) for s in np.random.SeedSequence(params.seed).generate_state(params.starts)]
    states, actions, alive = true_rollouts(
        env, _policy(params, ctx, env.action_space.shape[0]), seeds, max(params.horizons)
    )
    errors = cumulative_errors(
        ModelEnv(model, elites, env_name),
        states,
        actions,
        torch.Generator().manual_seed(params.seed + 1),
    )
    table = error_table(errors, alive, params.horizons)
    pd.DataFrame(table).to_csv(ctx.out_dir / "model_error.csv", index=False)
    title = f"{env_name}-{meta.get('level') or 'data'} ({params.policy} policy)"
    plot_model_error({title: table}, ctx.out_dir / "fig4.png")
    ctx.log("model error: " + ", ".join(f"H={r['horizon']}: {r['mean']:.3g}" for r in table))
    return StageResult(
        outputs={"table": "model_error.csv", "figure": "fig4.png"},
        metrics={"rows": table},
        extra={"dataset": meta},
    )


def summarise(manifest: dict) -> str:
    """``error H1 0.0123 H5 0.25``: the mean error at each horizon ("" when not recorded)."""
    table = metrics_of(manifest).get("rows")
    if not isinstance(table, list):
        return ""
    cells = [
        f"H{r['horizon']} {number(r['mean'])}"
        for r in table
        if isinstance(r, dict) and "horizon" in r and "mean" in r
    ]
    return "error " + " ".join(cells) if cells else ""


STAGE = StageSpec(
    name="eval-model-error",
    params_type=EvalModelErrorParams,
    inputs=("dataset", "model", "policy?"),
    run=run,
    module=__name__,
    main_params=("policy", "starts", "seed"),
    summarise=summarise,
)
