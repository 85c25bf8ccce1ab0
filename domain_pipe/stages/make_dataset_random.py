"""Stage ``make-dataset-random``: uniform random actions in a MuJoCo env (D4RL ``random``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from domain_pipe.data.checks import require_choice, require_nonnegative, require_positive
from domain_pipe.envs.registry import MUJOCO_ENVS
from domain_pipe.stages.dataset_output import publish_dataset
from domain_pipe.stages.summaries import dataset_summary
from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class MakeRandomDatasetParams:
    env: str = "hopper"  # hopper | halfcheetah | walker2d
    transitions: int = 1_000_000  # dataset size (D4RL: 1M)
    seed: int = 0  # seeds resets and actions

    def __post_init__(self) -> None:
        require_choice(self, "env", MUJOCO_ENVS)
        require_positive(self, "transitions")
        require_nonnegative(self, "seed")


def run_random(ctx: RunContext) -> StageResult:
    from domain_pipe.data.collect import collect_transitions
    from domain_pipe.envs.make import make_env

    params: MakeRandomDatasetParams = ctx.params
    env = make_env(params.env)
    rng = np.random.default_rng(params.seed)
    shape = env.action_space.shape
    batch = collect_transitions(
        env,
        lambda obs: rng.uniform(-1.0, 1.0, shape),
        params.transitions,
        np.random.default_rng(params.seed + 1),
        f"generated:{params.env}-random",
        progress=lambda t: ctx.progress("collect-random", t, params.transitions),
    )
    return publish_dataset(ctx, batch, params.env, "random")


STAGE = StageSpec(
    name="make-dataset-random",
    params_type=MakeRandomDatasetParams,
    inputs=(),
    run=run_random,
    module=__name__,
    main_params=("env", "transitions", "seed"),
    summarise=dataset_summary,
)
