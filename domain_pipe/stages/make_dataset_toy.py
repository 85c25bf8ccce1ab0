"""Stage ``make-dataset-toy``: the paper's toy-MDP dataset in D4RL HDF5 layout."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from domain_pipe.data.checks import require_nonnegative
from domain_pipe.data.toy import ToyDataConfig, generate_toy_dataset
from domain_pipe.envs.registry import TOY_ENV
from domain_pipe.stages.dataset_output import publish_dataset
from domain_pipe.stages.summaries import dataset_summary
from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class MakeToyDatasetParams(ToyDataConfig):
    seed: int = 0  # seeds the dataset's numpy Generator (s0, actions, transitions)

    def __post_init__(self) -> None:
        super().__post_init__()
        require_nonnegative(self, "seed")


def run(ctx: RunContext) -> StageResult:
    params: MakeToyDatasetParams = ctx.params
    batch = generate_toy_dataset(params, np.random.default_rng(params.seed))
    return publish_dataset(
        ctx,
        batch,
        TOY_ENV,
        None,
        metadata={"behaviour_std": params.behaviour_std, "seed": params.seed},
    )


STAGE = StageSpec(
    name="make-dataset-toy",
    params_type=MakeToyDatasetParams,
    inputs=(),
    run=run,
    module=__name__,
    main_params=("transitions", "seed"),
    summarise=dataset_summary,
)
