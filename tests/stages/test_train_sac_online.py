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


def test_choose_medium_at_a_given_return_takes_the_first_snapshot_reaching_it():
    log = [{"step": s, "return_mean": r} for s, r in [(1, 10), (2, 200), (3, 400), (4, 300)]]
    assert choose_medium(log, [1, 2, 3, 4], 3, medium_return=200.0) == (2, 200.0, 300.0)
    assert choose_medium(log, [1, 3, 4], 3, medium_return=200.0)[0] == 3  # only snapshots count
    assert choose_medium(log, [1, 2, 3, 4], 3, medium_return=500.0)[0] == 4  # none: the last


def test_target_level_medium_is_the_envs_d4rl_medium_score_and_excludes_target_score():
    from domain_pipe.agents.online_config import OnlineSACConfig, target_score_of
    from domain_pipe.data.checks import ParamError

    medium = OnlineSACConfig(target_level="medium")
    assert target_score_of(medium, "hopper") == 44.0
    assert target_score_of(medium, "halfcheetah") == 40.0
    assert target_score_of(OnlineSACConfig(target_score=93.0), "hopper") == 93.0
    assert target_score_of(OnlineSACConfig(), "hopper") is None
    with pytest.raises(ParamError, match="not both"):
        OnlineSACConfig(target_level="medium", target_score=40.0)
    with pytest.raises(ParamError, match="must be medium or none"):
        OnlineSACConfig(target_level="expert")
    with pytest.raises(ParamError, match="no D4RL medium level"):
        target_score_of(medium, "toy")


def test_a_run_to_the_medium_level_gives_medium_replay_and_refuses_expert_data(tmp_path):
    """hopper's medium level (44, a return of about 1412) is out of a 400-step run's reach: the
    cap ends it, the record says which target it had, medium-replay is its whole buffer, and
    expert data from it is refused (it has no expert policy)."""
    from domain_pipe.core.errors import UserError

    pipeline = _pipeline(tmp_path)
    online = {**TINY["online"], "total_steps": 400, "target_level": "medium", "level_evals": 1}
    planned = pipeline.plan_stage("train-sac-online", "smoke", {**TINY, "online": online})
    sac = pipeline.execute(planned, {}, "smoke", "cpu", Hooks()).ref
    metrics = sac.manifest["metrics"]
    assert (metrics["target_score"], metrics["target_level"]) == (44.0, "medium")
    assert metrics["target_reached"] is False and metrics["sac_steps"] == 400
    assert "final return" in summarise(sac.manifest)
    assert "target 44 (D4RL's medium level) not reached" in summarise(sac.manifest)
    summary = json.loads(sac.file("snapshots").read_text())
    assert summary["medium_step"] == 400  # nothing reached 44: the last snapshot
    replay = pipeline.plan_stage(
        "make-dataset-mujoco", "smoke", {"env": "hopper", "level": "medium-replay"}, {"sac": sac}
    )
    data = pipeline.execute(replay, {"sac": sac}, "smoke", "cpu", Hooks()).ref
    behaviour = data.manifest["dataset"]["behaviour"]
    assert behaviour["target_level"] == "medium" and behaviour["snapshot_steps"] == {"medium": 400}
    assert data.manifest["metrics"]["transitions"] == summary["replay_counts"]["400"]
    expert = pipeline.plan_stage(
        "make-dataset-mujoco", "smoke", {"env": "hopper", "level": "expert"}, {"sac": sac}
    )
    with pytest.raises(UserError, match="stopped at D4RL's medium level"):
        pipeline.execute(expert, {"sac": sac}, "smoke", "cpu", Hooks())
    assert pipeline.store.get("make-dataset-mujoco", expert.key) is None
