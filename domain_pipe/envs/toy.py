"""The paper's one-dimensional toy MDP (§5, Table 4): its dynamics and reward (numpy only; the
gymnasium env is ``domain_pipe.envs.toy_env``).

State and action live in [-1, 1]; the reward is the current state, R(s, a) = s; the next state
is s' ~ N(mu(a), sigma(a)) with the piecewise mu, sigma of Table 4, independent of s, clipped to
the state space (mu reaches 1.2 at |a| = 1). Choices the paper leaves open, fixed here:
episodes last ``TOY_EPISODE_LENGTH`` = 10 steps and end by time limit (never terminal), and
s0 ~ Uniform[-1, 1]. The offline dataset is made in ``domain_pipe.data.toy``.
"""

from __future__ import annotations

import numpy as np

TOY_EPISODE_LENGTH = 10  # steps per episode, all ending by time limit

# Table 4: action-interval lower edges and (mu(a), sigma) per interval.
_EDGES = np.array([-0.6, -0.2, 0.2, 0.6])  # interval i is [edge_{i-1}, edge_i)


def toy_mean(a: np.ndarray) -> np.ndarray:
    """mu(a) of Table 4 (before clipping the sample to the state space)."""
    a = np.asarray(a, dtype=np.float64)
    pieces = [-a + 0.2, 5 * (a + 0.4) ** 2 + 0.6, -5 * a**2 + 1, 10 * (a - 0.4) ** 2 + 0.4, a + 0.2]
    return np.choose(np.searchsorted(_EDGES, a, side="right"), pieces)


def toy_std(a: np.ndarray) -> np.ndarray:
    """sigma(a) of Table 4."""
    interval = np.searchsorted(_EDGES, np.asarray(a), side="right")
    return np.array([0.06, 0.04, 0.02, 0.04, 0.06])[interval]


def toy_next_state(a: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """s' ~ N(mu(a), sigma(a)), clipped to [-1, 1]; ``a`` of any shape."""
    return np.clip(toy_mean(a) + toy_std(a) * rng.standard_normal(np.shape(a)), -1.0, 1.0)
