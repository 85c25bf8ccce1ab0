"""Online SAC trainer: outputs, and exact resume after an interruption (one short run and its
crash/resume; the loop's schedule, a shorter then longer run and refused resumes are tested with
a fake update in test_training_loops.py)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from domain_pipe.agents.networks import TanhGaussianActor
from domain_pipe.agents.online import CHECKPOINT_NAME, OnlineResult, train_online
from domain_pipe.agents.online_config import OnlineSACConfig, online_sac_defaults

TINY = OnlineSACConfig(
    total_steps=600,
    start_steps=100,
    eval_every=200,
    eval_episodes=2,
    snapshot_steps=(300,),
    checkpoint_every=100,
    sac=replace(
        online_sac_defaults(), actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=32
    ),
)
SEED = 7


def _train(
    config: OnlineSACConfig, workdir: Path, env: str = "hopper", seed: int = SEED, **kwargs
) -> OnlineResult:
    return train_online(config, env, workdir, seed, **kwargs)


class _Interrupt(Exception):
    """Simulated crash raised from the progress callback."""


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> OnlineResult:
    """One uninterrupted run."""
    return _train(TINY, tmp_path_factory.mktemp("reference"))


def _assert_same_run(result: OnlineResult, reference: OnlineResult, assert_states_equal) -> None:
    assert result.steps == reference.steps == TINY.total_steps
    assert_states_equal(result.agent.state_dict(), reference.agent.state_dict())
    assert_states_equal(result.replay.state_dict(), reference.replay.state_dict())
    assert result.eval_log == reference.eval_log
    assert result.episode_log == reference.episode_log
    assert result.replay_counts == reference.replay_counts
    for step, path in reference.snapshots.items():
        assert_states_equal(
            torch.load(result.snapshots[step], weights_only=True),
            torch.load(path, weights_only=True),
        )
    eval_file = "eval.jsonl"
    assert (result.workdir / eval_file).read_text() == (reference.workdir / eval_file).read_text()


def test_crash_then_resume_equals_uninterrupted(
    tmp_path: Path, reference: OnlineResult, assert_states_equal
) -> None:
    def crash(step: int, total: int, info: dict) -> None:
        if step == 450:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        _train(TINY, tmp_path, progress=crash)
    saved = torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)
    assert 300 <= saved["step"] < 450  # the resume replays the steps since the checkpoint
    _assert_same_run(_train(TINY, tmp_path), reference, assert_states_equal)


def test_checkpoints_sit_at_episode_boundaries(reference: OnlineResult) -> None:
    saved = torch.load(reference.workdir / CHECKPOINT_NAME, weights_only=True)
    last = saved["replay"]["size"] - 1
    assert saved["replay"]["data"]["terminals"][last] or saved["replay"]["data"]["timeouts"][last]
    assert saved["episode_log"][-1][0] == saved["step"]


def test_outputs(reference: OnlineResult) -> None:
    workdir = reference.workdir
    assert [record["step"] for record in reference.eval_log] == [200, 400, 600]
    lines = [json.loads(line) for line in (workdir / "eval.jsonl").read_text().splitlines()]
    assert lines == reference.eval_log and len(lines[0]["returns"]) == 2
    assert sorted(reference.snapshots) == [300, 600] and reference.replay_counts == {
        300: 300,
        600: 600,
    }
    actor = TanhGaussianActor(11, 3, (16, 16))
    actor.load_state_dict(torch.load(reference.snapshots[300], weights_only=True))
    medium_replay = reference.replay.to_transition_batch(reference.replay_counts[300])
    assert len(medium_replay) == 300 and medium_replay.obs_dim == 11
    assert medium_replay.episode_returns().size == len(
        [e for e in reference.episode_log if e[0] <= 300]
    )
    replay_state = torch.load(reference.replay_path, weights_only=True)
    assert replay_state["total_added"] == 600
    summary = json.loads((workdir / "result.json").read_text())
    assert summary["snapshots"] == {"300": "snapshot_300.pt", "600": "snapshot_600.pt"}


def test_config_round_trips_through_a_dict() -> None:
    from domain_pipe.store.stage import make_params, params_dict

    assert make_params(OnlineSACConfig, json.loads(json.dumps(params_dict(TINY))), "c") == TINY


def test_runs_on_the_toy_env(tmp_path: Path) -> None:
    pytest.importorskip("domain_pipe.data.toy")
    config = replace(TINY, total_steps=80, start_steps=40, eval_every=40, snapshot_steps=())
    result = _train(config, tmp_path, env="toy")
    assert [record["lengths"] for record in result.eval_log] == [[10, 10], [10, 10]]
    assert len(result.episode_log) == 8 and result.replay.to_transition_batch().num_episodes == 8
