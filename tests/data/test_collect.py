"""Rollout collection: exact budget, episode flags, medium-expert concatenation."""

from __future__ import annotations

import numpy as np

from domain_pipe.data.collect import collect_transitions, concatenate
from domain_pipe.envs.toy_env import ToyEnv


def _collect(n: int, seed: int = 0):
    env = ToyEnv(episode_length=10)
    rng = np.random.default_rng(seed)
    return collect_transitions(
        env, lambda obs: rng.uniform(-1, 1, 1), n, np.random.default_rng(seed + 1), source="test"
    )


def test_budget_flags_and_continuity():
    batch = _collect(25)
    assert len(batch) == 25
    assert list(batch.episode_starts) == [0, 10, 20]
    assert batch.timeouts[[9, 19]].all() and batch.timeouts.sum() == 2  # last episode cut, no flag
    assert not batch.terminals.any()
    inside = np.setdiff1d(np.arange(24), [9, 19])
    np.testing.assert_array_equal(batch.observations[inside + 1], batch.next_observations[inside])
    np.testing.assert_array_equal(batch.rewards, batch.observations[:, 0])  # toy: R(s, a) = s


def test_same_seed_same_data():
    a, b, c = _collect(30, 1), _collect(30, 1), _collect(30, 2)
    np.testing.assert_array_equal(a.observations, b.observations)
    assert not np.array_equal(a.actions, c.actions)


def test_concatenate_keeps_episodes_apart():
    first, second = _collect(25, 0), _collect(20, 1)
    both = concatenate(first, second, "me")
    assert len(both) == 45
    assert list(both.episode_starts) == [0, 10, 20, 25, 35]
    assert both.timeouts[24]  # the cut episode of the first part now ends with a flag
    np.testing.assert_array_equal(both.actions[25:], second.actions)
