"""Evaluate a policy in the true environment with explicitly seeded episodes."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np

from domain_pipe.agents.sac import SAC


def evaluation_seeds(seed: int, eval_index: int, episodes: int) -> list[int]:
    """Reset seeds of one evaluation round, independent of every training RNG.

    Args: seed: the run's seed; eval_index: which evaluation round; episodes: how many.
    Returns: ``episodes`` ints in [0, 2**31).
    """
    sequence = np.random.SeedSequence([seed, 0xE7A1, eval_index])
    return [int(s) for s in sequence.generate_state(episodes, dtype=np.uint32) >> 1]


def evaluate_policy(
    agent: SAC,
    env: gym.Env,
    seeds: Sequence[int],
    observe: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[list[float], list[int]]:
    """Run one deterministic-policy episode per seed.

    Args:
        agent: acts with ``deterministic=True`` (no noise, no RNG).
        env: the true environment (its state is reset for every episode).
        seeds: one reset seed per episode.
        observe: what the policy sees of each observation (an attack); None: the observation.

    Returns: undiscounted returns and episode lengths, one per seed.
    """
    returns, lengths = [], []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        total, length, done = 0.0, 0, False
        while not done:
            seen = observe(obs) if observe is not None else obs
            obs, reward, terminated, truncated, _ = env.step(agent.act(seen, deterministic=True))
            total, length = total + float(reward), length + 1
            done = terminated or truncated
        returns.append(total)
        lengths.append(length)
    return returns, lengths
