"""The one in-memory dataset type every reader returns and every consumer takes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class TransitionBatch:
    """Offline transitions (s, a, r, s', done) with their episode structure.

    Arrays are float32 (``done`` and ``timeout`` are bool); N transitions:
      observations      (N, obs_dim)
      actions           (N, act_dim)
      rewards           (N,)
      next_observations (N, obs_dim)
      terminals         (N,)  true termination (done=1 in the Bellman backup)
      timeouts          (N,)  episode cut by a time limit (not terminal)
    ``episode_starts`` (E,) holds the index of each episode's first transition, ascending,
    starting at 0; episode i spans [episode_starts[i], episode_starts[i+1]).
    ``source`` says where the data came from (``d4rl:<path>``, ``minari:<id>``,
    ``generated:<key>``).
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    episode_starts: np.ndarray
    source: str = "memory"
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.observations)
        for name in ("actions", "rewards", "next_observations", "terminals", "timeouts"):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"{name} has {len(getattr(self, name))} rows, observations has {n}"
                )

    def __len__(self) -> int:
        return len(self.observations)

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    @property
    def num_episodes(self) -> int:
        return len(self.episode_starts)

    def episode_bounds(self) -> list[tuple[int, int]]:
        """[(start, end)) index pairs, one per episode."""
        ends = list(self.episode_starts[1:]) + [len(self)]
        return [(int(s), int(e)) for s, e in zip(self.episode_starts, ends)]

    def episode_returns(self, complete_only: bool = True) -> np.ndarray:
        """Undiscounted return of each episode; ``complete_only`` keeps episodes that end in a
        terminal or a timeout flag (the last episode of a file may be cut without a flag)."""
        out = []
        for start, end in self.episode_bounds():
            if complete_only and not (self.terminals[end - 1] or self.timeouts[end - 1]):
                continue
            out.append(float(self.rewards[start:end].sum()))
        return np.asarray(out, dtype=np.float64)
