"""Stage ``make-dataset-toy``: the paper's toy-MDP dataset in D4RL HDF5 layout."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from domain_pipe.data.d4rl import write_d4rl
from domain_pipe.data.toy import ToyDataConfig, generate_toy_dataset
from domain_pipe.data.validate import describe
from domain_pipe.store.stage import RunContext, StageResult, StageSpec

DATASET_FILE = "dataset.hdf5"


@dataclass(frozen=True)
class MakeToyDatasetParams(ToyDataConfig):
    seed: int = 0  # seeds the dataset's numpy Generator (s0, actions, transitions)


def run(ctx: RunContext) -> StageResult:
    params: MakeToyDatasetParams = ctx.params
    batch = generate_toy_dataset(params, np.random.default_rng(params.seed))
    write_d4rl(ctx.out_dir / DATASET_FILE, batch,
               metadata={"env": "toy", "behaviour_std": params.behaviour_std, "seed": params.seed})
    summary = describe(batch, env=None)
    ctx.log(f"toy dataset: {summary['transitions']} transitions, {summary['episodes']} episodes")
    return StageResult(outputs={"dataset": DATASET_FILE}, metrics=summary,
                       extra={"dataset": {"env": "toy", "source": "generated:toy"}})


STAGE = StageSpec(name="make-dataset-toy", params_type=MakeToyDatasetParams, inputs=(),
                  run=run, module=__name__)
