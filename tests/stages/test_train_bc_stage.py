"""Stage train-bc: its params, its summary line and its spec (a dataset is its only input)."""

from __future__ import annotations

import pytest

from domain_pipe.agents.bc_config import BCConfig
from domain_pipe.stages.train_bc import STAGE, TrainBCParams, summarise
from domain_pipe.store.stage import ParamError


def test_the_stage_reads_a_dataset_alone():
    assert STAGE.name == "train-bc" and STAGE.inputs == ("dataset",)
    assert TrainBCParams().method == BCConfig()
    with pytest.raises(ParamError):
        TrainBCParams(seed=-1)


def test_the_summary_is_the_score_and_its_window():
    metrics = {"final_score": 31.25, "score_of": "mean of the last 5 evaluations"}
    assert summarise({"metrics": metrics}) == "score 31.2 (last 5 evals)"
    returns = {
        "final_score": None,
        "final_return": 6.5,
        "score_of": "mean of the last 2 evaluations",
    }
    assert summarise({"metrics": returns}) == "return 6.50 (last 2 evals)"
    assert summarise({"metrics": {"evaluations": 0}}) == "no evaluations"
