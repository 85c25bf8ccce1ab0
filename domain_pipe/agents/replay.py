"""A FIFO replay buffer of preallocated tensors on the training device."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from domain_pipe.data.batch import TransitionBatch

FIELDS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")


class ReplayBuffer:
    """Transitions (s, a, r, s', terminal, timeout) in insertion order until it wraps.

    ``total_added`` counts every transition ever added; while ``total_added <= capacity`` row i
    is the i-th transition added, so the data up to any earlier count is ``[:count]`` in order.

    Args:
        capacity: maximum number of rows; the oldest row is overwritten first.
        obs_dim, act_dim: sizes of s and a.
        device: where the tensors live.
    """

    def __init__(
        self, capacity: int, obs_dim: int, act_dim: int, device: torch.device | str = "cpu"
    ) -> None:
        self.capacity, self.obs_dim, self.act_dim = capacity, obs_dim, act_dim
        self.device = torch.device(device)
        self.data: dict[str, Tensor] = {
            "observations": torch.zeros(capacity, obs_dim, device=self.device),  # (C, o)
            "actions": torch.zeros(capacity, act_dim, device=self.device),  # (C, a)
            "rewards": torch.zeros(capacity, device=self.device),  # (C,)
            "next_observations": torch.zeros(capacity, obs_dim, device=self.device),  # (C, o)
            "terminals": torch.zeros(capacity, dtype=torch.bool, device=self.device),  # (C,)
            "timeouts": torch.zeros(capacity, dtype=torch.bool, device=self.device),  # (C,)
        }
        self.pointer = 0  # next row to write
        self.size = 0  # rows holding data
        self.total_added = 0  # transitions ever added

    def __len__(self) -> int:
        return self.size

    def add_batch(self, **rows: Tensor | np.ndarray) -> None:
        """Append N transitions (FIFO). Keyword args are the six FIELDS, each with N leading
        rows."""
        if set(rows) != set(FIELDS):
            raise KeyError(f"add_batch needs exactly {FIELDS}, got {sorted(rows)}")
        tensors = {
            name: torch.as_tensor(value, device=self.device).to(self.data[name].dtype)
            for name, value in rows.items()
        }
        count = len(tensors["observations"])
        if count > self.capacity:  # only the newest rows survive
            tensors = {name: t[-self.capacity :] for name, t in tensors.items()}
            self.total_added += count - self.capacity
            count = self.capacity
        first = min(count, self.capacity - self.pointer)  # rows before the end of the storage
        for name, tensor in tensors.items():
            tensor = tensor.reshape(count, *self.data[name].shape[1:])
            self.data[name][self.pointer : self.pointer + first] = tensor[:first]
            self.data[name][: count - first] = tensor[first:]
        self.pointer = (self.pointer + count) % self.capacity
        self.size = min(self.size + count, self.capacity)
        self.total_added += count

    def sample(self, batch_size: int, generator: torch.Generator) -> dict[str, Tensor]:
        """Uniform sample with replacement.

        Returns: observations (B, o), actions (B, a), rewards (B,), next_observations (B, o),
        terminals (B,) float (1 = true termination), timeouts (B,) float.
        """
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        indices = torch.randint(
            0, self.size, (batch_size,), generator=generator, device=self.device
        )  # (B,)
        return {name: tensor[indices].float() for name, tensor in self.data.items()}

    def ordered(self, count: int | None = None) -> dict[str, Tensor]:
        """The first ``count`` transitions ever added (default: all), in insertion order.

        Raises: ValueError if some of them were already overwritten.
        """
        count = self.total_added if count is None else count
        if count > self.total_added:
            raise ValueError(f"only {self.total_added} transitions were added, asked for {count}")
        if self.total_added > self.capacity:
            raise ValueError(
                f"the buffer wrapped ({self.total_added} > capacity {self.capacity}); "
                "early rows are lost"
            )
        return {name: tensor[:count] for name, tensor in self.data.items()}

    def to_transition_batch(
        self, count: int | None = None, source: str = "memory"
    ) -> TransitionBatch:
        """The first ``count`` transitions as a TransitionBatch (episodes split at
        terminal/timeout)."""
        arrays = {name: tensor.cpu().numpy().copy() for name, tensor in self.ordered(count).items()}
        ends = arrays["terminals"] | arrays["timeouts"]  # (N,)
        starts = np.concatenate([[0], np.flatnonzero(ends[:-1]) + 1]).astype(np.int64)
        return TransitionBatch(**arrays, episode_starts=starts, source=source)

    def state_dict(self) -> dict[str, object]:
        """Filled rows plus pointer/size/counters: plain tensors and ints (weights_only-safe)."""
        return {
            "capacity": self.capacity,
            "pointer": self.pointer,
            "size": self.size,
            "total_added": self.total_added,
            "data": {name: tensor[: self.size].cpu().clone() for name, tensor in self.data.items()},
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore from ``state_dict()``; a larger capacity is fine while the saved one never
        wrapped."""
        size, total_added = int(state["size"]), int(state["total_added"])
        wrapped = total_added > size
        if size > self.capacity or (wrapped and int(state["capacity"]) != self.capacity):
            raise ValueError(
                f"replay state (size {size}, capacity {state['capacity']}) "
                f"does not fit capacity {self.capacity}"
            )
        for name, tensor in state["data"].items():
            self.data[name][:size] = tensor.to(self.device)
        self.size, self.total_added = size, total_added
        self.pointer = int(state["pointer"]) if wrapped else size % self.capacity
