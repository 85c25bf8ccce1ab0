"""The README's main job: `repro toy` builds Fig. 6(a, b) from the toy MDP, then is a cache hit."""

from __future__ import annotations

import pandas as pd

from domain_pipe.store.dag import Pipeline, load_pipeline
from domain_pipe.store.store import Store
from domain_pipe.ui import stages_file


def test_toy_target_end_to_end(tmp_path):
    pipeline = Pipeline(load_pipeline(stages_file()), Store(tmp_path / "store"))
    plan = pipeline.plan("toy", "cpu")
    assert [p.node for p in plan] == ["toy-dataset", "toy-fig6a", "toy-model", "toy-fig6b"]
    outcomes = {o.node: o for o in pipeline.run(plan, "cpu")}
    assert not any(o.cached for o in outcomes.values())
    model = outcomes["toy-model"].ref.manifest["metrics"]
    assert model["stopped_early"] and len(model["elites"]) == 5
    fig6b = outcomes["toy-fig6b"].ref
    metrics = fig6b.manifest["metrics"]
    # accurate in the data region, uncertain outside it (issue: dynamics, "Must show")
    assert metrics["mean_abs_error_abs_a_below_0.2"] < 0.05
    assert metrics["spread_abs_a_above_0.8"] > 2 * metrics["spread_abs_a_below_0.2"]
    table = pd.read_csv(fig6b.file("table"))
    assert list(table.columns) == ["action", "true_mean", "true_std", "model_mean", "model_spread", "model_std"]
    assert fig6b.file("figure").stat().st_size > 10_000
    again = pipeline.run(pipeline.plan("toy", "cpu"), "cpu")
    assert all(o.cached for o in again)
