"""The offline dataset of the paper's toy MDP (§5, Table 4).

The MDP itself (dynamics, reward, gymnasium env) is ``domain_pipe.envs.toy``. The behaviour
policy is a ~ N(0, 0.35) clipped to [-1, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from domain_pipe.envs.toy import TOY_EPISODE_LENGTH, toy_next_state

from .batch import TransitionBatch
from .checks import require_positive

__all__ = ["ToyDataConfig", "generate_toy_dataset"]


@dataclass(frozen=True)
class ToyDataConfig:
    transitions: int = 1000  # dataset size (Table 4)
    episode_length: int = TOY_EPISODE_LENGTH  # steps per episode, all ending by time limit
    behaviour_std: float = 0.35  # behaviour policy a ~ N(0, behaviour_std), clipped

    def __post_init__(self) -> None:
        require_positive(self, "transitions", "episode_length", "behaviour_std")


def generate_toy_dataset(config: ToyDataConfig, rng: np.random.Generator) -> TransitionBatch:
    """Roll the behaviour policy in the toy MDP for ``config.transitions`` steps."""
    n, length = config.transitions, config.episode_length
    obs = np.empty(n)
    t_in_episode = np.arange(n) % length
    actions = np.clip(rng.normal(0.0, config.behaviour_std, size=n), -1.0, 1.0)
    next_obs = toy_next_state(actions, rng)
    starts = np.flatnonzero(t_in_episode == 0)
    obs[starts] = rng.uniform(-1.0, 1.0, size=len(starts))
    later = np.flatnonzero(t_in_episode != 0)
    obs[later] = next_obs[later - 1]
    timeouts = (t_in_episode == length - 1) | (np.arange(n) == n - 1)
    f32 = lambda x: x.astype(np.float32).reshape(n, 1)  # noqa: E731
    return TransitionBatch(
        observations=f32(obs),
        actions=f32(actions),
        rewards=obs.astype(np.float32),
        next_observations=f32(next_obs),
        terminals=np.zeros(n, dtype=bool),
        timeouts=timeouts,
        episode_starts=starts.astype(np.int64),
        source="generated:toy",
    )
