"""Collect offline transitions by running a behaviour policy in a true environment."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np

from domain_pipe.data.batch import TransitionBatch

Policy = Callable[[np.ndarray], np.ndarray]  # obs (obs_dim,) -> action (act_dim,)


def collect_transitions(
    env: gym.Env,
    policy: Policy,
    transitions: int,
    rng: np.random.Generator,
    source: str,
    progress: Callable[[int], None] | None = None,
) -> TransitionBatch:
    """Run ``policy`` for exactly ``transitions`` steps, resetting with seeds drawn from ``rng``.

    Episodes end where the env terminates (terminals) or truncates at its time limit
    (timeouts); the final episode is cut at the budget without a flag, as in D4RL.
    """
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    obs = np.empty((transitions, obs_dim), np.float32)
    actions = np.empty((transitions, act_dim), np.float32)
    next_obs = np.empty_like(obs)
    rewards = np.empty(transitions, np.float32)
    terminals = np.zeros(transitions, bool)
    timeouts = np.zeros(transitions, bool)
    starts = []
    current, done = None, True
    for t in range(transitions):
        if done:
            current, _ = env.reset(seed=int(rng.integers(2**31)))
            starts.append(t)
        action = np.asarray(policy(current), np.float32)
        nxt, reward, terminated, truncated, _ = env.step(action)
        obs[t], actions[t], next_obs[t], rewards[t] = current, action, nxt, reward
        terminals[t], timeouts[t] = terminated, truncated and not terminated
        current, done = nxt, terminated or truncated
        if progress is not None and (t + 1) % 1000 == 0:
            progress(t + 1)
    return TransitionBatch(
        obs,
        actions,
        rewards,
        next_obs,
        terminals,
        timeouts,
        np.asarray(starts, np.int64),
        source=source,
    )


def concatenate(first: TransitionBatch, second: TransitionBatch, source: str) -> TransitionBatch:
    """``first`` followed by ``second`` (medium-expert = medium + expert)."""

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(first, name), getattr(second, name)])

    # The first part's last episode may be cut without a flag; mark it so episodes stay apart.
    timeouts = cat("timeouts")
    if len(first) and not (first.terminals[-1] or first.timeouts[-1]):
        timeouts[len(first) - 1] = True
    return TransitionBatch(
        cat("observations"),
        cat("actions"),
        cat("rewards"),
        cat("next_observations"),
        cat("terminals"),
        timeouts,
        np.concatenate([first.episode_starts, second.episode_starts + len(first)]),
        source=source,
    )
