"""The oracle reading's error signal (``omega="oracle"``, issue 43; docs/design.md §6.4c): the
true error ‖ŝ' − s'‖₂ of each model pair (s, a, ŝ'), s' the true next state at (s, a).

Computed once per rollout, on the rows that enter the model buffer, and stored with them (the
model buffer's ``true_error`` column, ``TRUE_ERROR``); the ``OracleAtState`` reading weighs
each stored pair's state by it (ω = g / Σg, Eq. 11).

- MuJoCo (hopper, halfcheetah, walker2d): s' from the simulator (``SimulatorDynamics``), the
  probe's own definition (``true_error_probe.py``: the same norm of the same difference). Unlike
  the probe, no pair is left out where an observed velocity sits at the task's clip: its error
  is against the simulator's step from the clipped velocity (the probe's
  ``velocity_clip_share`` says how many such pairs there are).
- The toy: its dynamics draw s' ~ N(μ(a), σ(a)) clipped to [-1, 1], so there is no one true
  next state; s' here is clip(μ(a), -1, 1), the noise-free step (``envs/toy.py``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor

from domain_pipe.agents.model_based_config import oracle_env, refuse_without_oracle
from domain_pipe.agents.penalty_readings import TRUE_ERROR  # offline rows: 0 (s' is true)
from domain_pipe.agents.replay import ReplayBuffer

TrueNext = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (N, o), (N, a) -> (N, o)


class TrueNextState:
    """s' at arbitrary (s, a) pairs of one env: ``__call__(obs (N, o), act (N, a)) -> (N, o)``."""

    def __init__(self, env_name: str | None) -> None:
        refuse_without_oracle(env_name)
        name = oracle_env(env_name)
        if name == "toy":
            self.step: TrueNext = _toy_next_state
        else:
            from domain_pipe.envs.true_dynamics import SimulatorDynamics

            self.step = SimulatorDynamics(name).next_states

    def __call__(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        return self.step(obs, act)

    @torch.no_grad()
    def true_error(self, obs: Tensor, act: Tensor, model_next: Tensor) -> Tensor:
        """‖ŝ' − s'‖₂ per pair. Args: obs (N, o), act (N, a), model_next (N, o).
        Returns: (N,) float32 on ``obs``'s device."""
        true_next = self(obs.float().cpu().numpy(), act.float().cpu().numpy())  # (N, o)
        error = np.linalg.norm(model_next.float().cpu().numpy() - true_next, axis=-1)  # (N,)
        return torch.as_tensor(error, dtype=torch.float32, device=obs.device)


def _toy_next_state(obs: np.ndarray, act: np.ndarray) -> np.ndarray:
    """The toy's noise-free next state clip(μ(a), -1, 1) (independent of s). Returns (N, 1)."""
    from domain_pipe.envs.toy import toy_mean

    return np.clip(toy_mean(np.asarray(act, np.float64)), -1.0, 1.0).reshape(len(obs), -1)


class OracleBuffer(ReplayBuffer):
    """The model buffer of an oracle run: ``ReplayBuffer``'s rows plus the ``true_error``
    column (C,), written with them by ``add_batch`` (the six FIELDS and ``true_error``), drawn
    with them by ``sample`` and saved with them by ``state_dict`` (so a checkpoint holds it).

    A subclass rather than a column of ``ReplayBuffer`` itself: the online SAC run uses that
    class, and its key (with every MuJoCo dataset's) stays as it was."""

    def __init__(
        self, capacity: int, obs_dim: int, act_dim: int, device: torch.device | str = "cpu"
    ) -> None:
        super().__init__(capacity, obs_dim, act_dim, device)
        self.data[TRUE_ERROR] = torch.zeros(capacity, device=self.device)  # (C,)

    def add_batch(self, **rows: Tensor | np.ndarray) -> None:
        """Append N transitions with their ``true_error`` (N,) (FIFO, as ``ReplayBuffer``)."""
        if TRUE_ERROR not in rows:
            raise KeyError(f"an oracle buffer's rows need {TRUE_ERROR!r}, got {sorted(rows)}")
        error = torch.as_tensor(rows.pop(TRUE_ERROR), device=self.device).float().reshape(-1)
        pointer = self.pointer
        super().add_batch(**rows)
        error = error[-self.capacity :]  # only the newest rows survive, as the other columns
        count = len(error)
        first = min(count, self.capacity - pointer)
        self.data[TRUE_ERROR][pointer : pointer + first] = error[:first]
        self.data[TRUE_ERROR][: count - first] = error[first:]

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore from ``state_dict()``; refuses a state without the ``true_error`` column."""
        if TRUE_ERROR not in state["data"]:
            raise ValueError(f"replay state has no {TRUE_ERROR!r} column (not an oracle run's)")
        super().load_state_dict(state)
