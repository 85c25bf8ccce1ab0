"""Evaluation in the true env: seeds derived from (run seed, round) only, and exact episode sums."""

from __future__ import annotations

import random

import gymnasium as gym
import numpy as np
import pytest
import torch
from model_env_fakes import LinearGymEnv

from domain_pipe.agents.evaluation import evaluate_policy, evaluation_seeds
from domain_pipe.agents.sac import SAC
from domain_pipe.agents.sac_config import SACConfig
from domain_pipe.envs.make import make_env


class LinearAgent:
    """A deterministic stand-in for SAC: a = tanh(s W); refuses stochastic acting."""

    def __init__(self, obs_dim: int, act_dim: int, seed: int = 0):
        self.weight = np.random.default_rng(seed).normal(size=(obs_dim, act_dim)).astype(np.float32)
        self.calls = 0

    def act(self, obs, deterministic: bool = False, generator=None):
        assert deterministic, "evaluation must act deterministically"
        self.calls += 1
        return np.tanh(np.asarray(obs, np.float32) @ self.weight)


class CountdownEnv(gym.Env):
    """Episode of seed % 4 + 1 steps; step t (from 1) pays t; terminates (odd seeds) or
    truncates."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._t, self._length, self._terminal = 0, 0, False

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t, self._length, self._terminal = 0, seed % 4 + 1, seed % 2 == 1
        return np.zeros(1, np.float32), {}

    def step(self, action):
        assert self._t < self._length, "stepped past the end of the episode"
        self._t += 1
        end = self._t >= self._length
        return (
            np.full(1, self._t, np.float32),
            float(self._t),
            end and self._terminal,
            end and not self._terminal,
            {},
        )


def _hand_rollout(env: gym.Env, agent, seed: int) -> tuple[float, int]:
    """The same episode, stepped and summed by hand."""
    obs, _ = env.reset(seed=seed)
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, _ = env.step(agent.act(obs, deterministic=True))
        total += reward
        steps += 1
        if terminated or truncated:
            return total, steps


# -- evaluation_seeds ---------------------------------------------------------------------------
def test_seeds_are_deterministic_in_seed_and_round() -> None:
    assert evaluation_seeds(3, 7, 5) == evaluation_seeds(3, 7, 5)


def test_seeds_are_plain_ints_in_range() -> None:
    seeds = evaluation_seeds(0, 0, 50)
    assert len(seeds) == 50
    assert all(type(s) is int and 0 <= s < 2**31 for s in seeds)


def test_seeds_differ_across_episodes_rounds_and_runs() -> None:
    rounds = [evaluation_seeds(1, r, 10) for r in range(20)]
    everything = [s for seeds in rounds for s in seeds]
    assert len(set(everything)) == len(everything)
    assert set(evaluation_seeds(2, 0, 10)).isdisjoint(rounds[0])


def test_seeds_ignore_the_global_rngs() -> None:
    random.seed(0), np.random.seed(0), torch.manual_seed(0)
    first = evaluation_seeds(4, 2, 6)
    random.seed(1), np.random.seed(1), torch.manual_seed(1)
    random.random(), np.random.rand(), torch.rand(1)
    assert evaluation_seeds(4, 2, 6) == first


def test_seeds_do_not_advance_the_global_rngs() -> None:
    np.random.seed(5)
    expected = np.random.rand()
    np.random.seed(5)
    evaluation_seeds(0, 1, 4)
    assert np.random.rand() == expected


def test_zero_episodes_gives_no_seeds() -> None:
    assert evaluation_seeds(0, 0, 0) == []


# -- evaluate_policy ----------------------------------------------------------------------------
def test_returns_and_lengths_are_known_episode_sums() -> None:
    seeds = [0, 1, 2, 3, 6]  # lengths 1, 2, 3, 4, 3; returns 1 + ... + length
    returns, lengths = evaluate_policy(LinearAgent(1, 1), CountdownEnv(), seeds)
    assert lengths == [1, 2, 3, 4, 3]
    assert returns == [1.0, 3.0, 6.0, 10.0, 6.0]
    assert all(type(r) is float for r in returns) and all(type(n) is int for n in lengths)


def test_no_seeds_runs_nothing() -> None:
    agent = LinearAgent(1, 1)
    assert evaluate_policy(agent, CountdownEnv(), []) == ([], [])
    assert agent.calls == 0


def test_linear_env_matches_hand_rollouts() -> None:
    env, agent = LinearGymEnv(episode_length=7), LinearAgent(3, 2)
    seeds = evaluation_seeds(0, 0, 4)
    returns, lengths = evaluate_policy(agent, env, seeds)
    assert len(returns) == len(lengths) == len(seeds)
    assert lengths == [7] * 4
    for seed, ret in zip(seeds, returns):
        expected, steps = _hand_rollout(LinearGymEnv(episode_length=7), agent, seed)
        assert steps == 7
        assert ret == pytest.approx(expected, rel=1e-12, abs=1e-12)
    assert len(set(returns)) == 4  # the start state depends on the seed


def test_toy_env_is_repeatable_and_seed_driven() -> None:
    env, agent = make_env("toy"), LinearAgent(1, 1, seed=2)
    seeds = [11, 12, 13]
    first = evaluate_policy(agent, env, seeds)
    env.reset(seed=999)
    env.step(np.zeros(1, np.float32))  # disturb the env state between calls
    second = evaluate_policy(agent, env, seeds)
    assert first == second
    assert first[1] == [10, 10, 10]  # toy episodes end by time limit after 10 steps
    for seed, ret in zip(seeds, first[0]):
        assert ret == pytest.approx(_hand_rollout(make_env("toy"), agent, seed)[0], abs=1e-12)
    assert len(set(first[0])) == 3


def test_order_of_seeds_is_order_of_results() -> None:
    seeds = [3, 0, 2]
    returns, lengths = evaluate_policy(LinearAgent(1, 1), CountdownEnv(), seeds)
    assert lengths == [4, 1, 3] and returns == [10.0, 1.0, 6.0]


def test_real_sac_agent_evaluates_deterministically() -> None:
    config = SACConfig(actor_hidden=(8, 8), critic_hidden=(8, 8), batch_size=8)
    agent = SAC(3, 2, config, torch.Generator().manual_seed(0))
    torch.manual_seed(0)
    a = evaluate_policy(agent, LinearGymEnv(episode_length=5), [1, 2])
    torch.manual_seed(1)  # no noise drawn: the global RNG does not matter
    b = evaluate_policy(agent, LinearGymEnv(episode_length=5), [1, 2])
    assert a == b and a[1] == [5, 5]
