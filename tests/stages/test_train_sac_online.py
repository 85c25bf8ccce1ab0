"""The online SAC stage resumes from its scratch checkpoints after an interruption."""

from __future__ import annotations

import json

import pytest
import torch

from domain_pipe.core.graph_file import find_graph
from domain_pipe.stages.train_sac_online import choose_medium, summarise
from domain_pipe.store.pipeline import Hooks, Pipeline, load_pipeline
from domain_pipe.store.store import Store

TINY = {
    "env": "hopper",
    "seed": 3,
    "online": {
        "total_steps": 600,
        "start_steps": 200,
        "eval_every": 200,
        "eval_episodes": 1,
        "checkpoint_every": 150,
        "sac": {"actor_hidden": [32, 32], "critic_hidden": [32, 32]},
    },
}


class Interrupt(Exception):
    pass


def _pipeline(root) -> Pipeline:
    return Pipeline(load_pipeline(find_graph()), Store(root))


def _stop_at(step_limit: int) -> Hooks:
    def progress(description, completed, total):
        if completed >= step_limit:
            raise Interrupt

    return Hooks(progress=progress)


def test_interrupted_run_resumes_and_equals_an_uninterrupted_one(tmp_path):
    crashed = _pipeline(tmp_path / "a")
    planned = crashed.plan_stage("train-sac-online", "smoke", TINY)
    with pytest.raises(Interrupt):
        crashed.execute(planned, {}, "smoke", "cpu", _stop_at(500))  # progress every 250
    scratch = crashed.store.scratch_dir("train-sac-online", planned.key)
    assert (scratch / "sac" / "checkpoint.pt").exists()  # resumable state survived the crash
    assert crashed.store.get("train-sac-online", planned.key) is None  # nothing published
    resumed = crashed.execute(planned, {}, "smoke", "cpu", Hooks())
    assert not scratch.exists()  # removed once the artifact is published

    clean = _pipeline(tmp_path / "b")
    straight = clean.execute(
        clean.plan_stage("train-sac-online", "smoke", TINY), {}, "smoke", "cpu", Hooks()
    )
    assert straight.ref.key == resumed.ref.key
    assert resumed.ref.file("eval_log").read_text() == straight.ref.file("eval_log").read_text()
    final = f"actor_{TINY['online']['total_steps']}.pt"
    a = torch.load(resumed.ref.path / final, weights_only=True)
    b = torch.load(straight.ref.path / final, weights_only=True)
    assert all(torch.equal(a[k], b[k]) for k in a)
    summary = json.loads(resumed.ref.file("snapshots").read_text())
    assert summary["expert_step"] == 600 and str(summary["medium_step"]) in summary["snapshots"]


def test_choose_medium_takes_the_earliest_snapshot_at_a_third_of_expert():
    log = [
        {"step": s, "return_mean": r}
        for s, r in [(1, 10), (2, 200), (3, 400), (4, 900), (5, 900), (6, 900)]
    ]
    assert choose_medium(log, [1, 2, 3, 4, 5, 6], 3) == (3, 400.0, 900.0)
    assert choose_medium(log, [1, 2, 4, 5, 6], 3)[0] == 4  # only snapshots count
    assert choose_medium(log, [1, 2, 3, 4, 5, 6], 4) == (3, 400.0, 775.0)  # level: last 4 evals


@pytest.mark.parametrize("target, steps", [(-50.0, 200), (1000.0, 400)])
def test_the_stage_records_steps_cap_and_whether_the_target_was_reached(tmp_path, target, steps):
    # -50: below any return, reached at the first evaluation; 1000: never, the cap ends it
    pipeline = _pipeline(tmp_path)
    online = {**TINY["online"], "total_steps": 400, "target_score": target, "level_evals": 1}
    planned = pipeline.plan_stage("train-sac-online", "smoke", {**TINY, "online": online})
    outcome = pipeline.execute(planned, {}, "smoke", "cpu", Hooks())
    metrics = outcome.ref.manifest["metrics"]
    assert metrics["sac_steps"] == steps and metrics["step_cap"] == 400
    assert metrics["target_score"] == target and metrics["target_reached"] == (steps == 200)
    assert json.loads(outcome.ref.file("snapshots").read_text())["expert_step"] == steps
    verdict = "reached" if steps == 200 else "not reached (the cap ended it)"
    assert f"after {steps} of 400 steps, target {target:g} {verdict}" in summarise(
        outcome.ref.manifest
    )
