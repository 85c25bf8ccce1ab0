"""Behaviour cloning as Table 2's reference (agents/bc.py): its loss falls on a synthetic
dataset, and it is evaluated and scored by the offline methods' protocol."""

from __future__ import annotations

import numpy as np
import pytest

from domain_pipe.agents.bc import BCConfig, last_mean, train_bc
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.checks import ParamError


def _batch(n: int = 512, seed: int = 0) -> TransitionBatch:
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, 3)).astype(np.float32)
    act = np.tanh(obs @ np.array([[0.8], [-0.5], [0.3]], np.float32))  # a learnable policy
    return TransitionBatch(
        observations=obs,
        actions=act,
        rewards=np.zeros(n, np.float32),
        next_observations=obs,
        terminals=np.zeros(n, bool),
        timeouts=np.zeros(n, bool),
        episode_starts=np.array([0]),
    )


def test_bc_loss_decreases_on_a_synthetic_dataset(tmp_path):
    config = BCConfig(hidden=(32, 32), total_steps=300, eval_every=100, batch_size=64)
    result = train_bc(config, _batch(), None, tmp_path, seed=0)
    assert len(result.losses) == 300
    first, last = np.mean(result.losses[:20]), np.mean(result.losses[-20:])
    assert last < 0.2 * first
    losses = [r["bc_loss"] for r in result.eval_log]
    assert losses == sorted(losses, reverse=True)  # each epoch's mean below the previous one
    assert [r["step"] for r in result.eval_log] == [100, 200, 300]
    assert (tmp_path / "eval.jsonl").read_text().count("\n") == 3
    assert result.final_score is None and result.final_return is None  # no env: no episodes


def test_the_same_seed_gives_the_same_run(tmp_path):
    config = BCConfig(hidden=(16,), total_steps=50, eval_every=25, batch_size=32)
    a = train_bc(config, _batch(), None, tmp_path / "a", seed=3)
    b = train_bc(config, _batch(), None, tmp_path / "b", seed=3)
    assert a.losses == b.losses


def test_the_final_score_is_the_mean_of_the_last_evaluations_never_the_best():
    log = [{"normalized_score": s} for s in (90.0, 10.0, 20.0, None)]
    assert last_mean(log, "normalized_score", 3) == 15.0


@pytest.mark.parametrize("field", ["total_steps", "eval_every", "eval_episodes", "lr"])
def test_bad_budgets_are_refused(field):
    with pytest.raises(ParamError):
        BCConfig(**{field: 0})
