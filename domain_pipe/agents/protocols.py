"""The small types the engine's modules share, so that none imports another only to name its types
(docs/architecture.md, "The house"): the metrics dict, the learned dynamics the agents take
(``ModelEnvLike``, implemented by ``dynamics/model_env.py``), and what ``seed_stack.py`` and
``penalty_readings.py`` read of the agents they are handed (``SeedLike``, ``AgentLike``:
implemented by ``sac.SAC`` and ``model_based.ModelBasedAgent``).

It imports torch and nothing of the project but, for annotations, ``replay`` and ``sac_config``
(which ``sac.py`` and ``online.py`` import anyway): every module reachable from here is in the
chain of each stage that reaches ``sac.py`` (train-sac-online, the MuJoCo data), so an edit of
the DOMAIN parts (``model_based.py``, ``penalty_readings.py``, ``discriminator.py``, their
configs) no longer moves those stages' keys, as it did while ``seed_stack.py`` named
``ModelBasedAgent`` back (docs/architecture.md, "The house").
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import torch
from torch import Tensor, nn

if TYPE_CHECKING:
    from domain_pipe.agents.replay import ReplayBuffer
    from domain_pipe.agents.sac_config import SACConfig

__all__ = ["AgentLike", "DiscriminatorLike", "Metrics", "ModelEnvLike", "RolloutPolicy", "SeedLike"]

Metrics = dict[str, Tensor]  # detached scalars (or (S,) stacks of them) by name
RolloutPolicy = Callable[[Tensor], Tensor]  # obs (N, o) -> action (N, a); brings its generator


class ModelEnvLike(Protocol):
    """What the engine needs from the learned dynamics (``domain_pipe.dynamics``)."""

    elites: Tensor | list[int]  # (M,) indices of the elite members

    def step(
        self, obs: Tensor, act: Tensor, generator: torch.Generator
    ) -> tuple[Tensor, Tensor, Tensor]:
        """(N, o), (N, a) → next_obs (N, o), reward (N,), done (N,) bool; one random elite per
        row."""

    def rollout(
        self, policy: RolloutPolicy, start_obs: Tensor, horizon: int, generator: torch.Generator
    ) -> dict[str, Tensor]:
        """H steps from (N, o): observations, actions, rewards, next_observations, terminals
        (H, N, ·); alive (H, N) bool, True where step t is a real transition (the row had not
        terminated before)."""

    def next_state_noise(
        self, num_pairs: int, num_samples: int, generator: torch.Generator
    ) -> dict[str, Tensor]:
        """The draws of ``next_states`` for m samples at N pairs."""

    def next_states(self, obs: Tensor, act: Tensor, noise: dict[str, Tensor]) -> Tensor:
        """m next states from the ensemble Gaussian at given draws: (N, o), (N, a) → (m, N, o);
        draws nothing (a stacked update runs it under ``vmap``)."""

    def model(self, obs: Tensor, act: Tensor) -> tuple[Tensor, Tensor]:
        """Every member's mean and log-variance of [Δs, r]: each (E, N, o+1)."""


class DiscriminatorLike(Protocol):
    """What the engine reads of the discriminators (``discriminator.DynamicsDiscriminator``)."""

    optimizer: torch.optim.Optimizer

    def log_ratio(self, obs: Tensor, act: Tensor, next_obs: Tensor) -> Tensor: ...

    def draw_noise(
        self, offline: dict[str, Tensor], model: dict[str, Tensor], generator: torch.Generator
    ) -> dict[str, Tensor]: ...

    def loss(
        self, offline: dict[str, Tensor], model: dict[str, Tensor], noise: dict[str, Tensor]
    ) -> tuple[Tensor, Metrics]: ...


class SeedLike(Protocol):
    """What ``SeedStack`` reads of each seed it steps (a ``SAC``): its identity (dims, config,
    precision, device), its networks, SAC's losses and its target update. The optimisers are
    read by name (``getattr``)."""

    obs_dim: int
    act_dim: int
    config: Any  # SACConfig for SAC, ModelBasedConfig for the model-based agent
    precision: str
    device: torch.device
    nets: nn.Module

    @property
    def sac_config(self) -> SACConfig: ...

    @property
    def alpha(self) -> Tensor: ...

    def critic_loss(
        self, batch: dict[str, Tensor], noise: dict[str, Tensor]
    ) -> tuple[Tensor, Metrics]: ...

    def actor_loss(
        self, batch: dict[str, Tensor], noise: dict[str, Tensor]
    ) -> tuple[Tensor, Tensor, Metrics]: ...

    def alpha_loss(self, log_prob: Tensor) -> Tensor: ...

    def soft_update_target(self) -> None: ...


class AgentLike(SeedLike, Protocol):
    """What the penalty readings read of the agent, and ``SeedStack`` of a model-based lead (a
    ``ModelBasedAgent``): the method's config, the discriminators, the critic and the penalty's
    parts, the step's draws and weights."""

    config: Any  # a ModelBasedConfig (named not, to keep model_based_config out of the chain)
    discriminator: DiscriminatorLike | None
    critic: nn.Module

    def draw_step(
        self,
        offline_buffer: ReplayBuffer,
        model_buffer: ReplayBuffer,
        model_env: ModelEnvLike,
        generator: torch.Generator,
    ) -> dict[str, dict[str, Tensor]]: ...

    def batch_weights(
        self, batch: dict[str, Tensor], model_env: ModelEnvLike, noise: dict[str, Tensor]
    ) -> tuple[dict[str, Tensor], Metrics]: ...

    def penalty_rows(self, batch: dict[str, Tensor]) -> dict[str, Tensor]: ...

    def model_error_g(
        self, obs: Tensor, act: Tensor, model_env: ModelEnvLike, noise: dict[str, Tensor]
    ) -> Tensor: ...

    def penalty_action_noise(
        self, num_states: int, generator: torch.Generator, device: torch.device
    ) -> dict[str, Tensor]: ...

    def penalty_actions(
        self, obs: Tensor, next_obs: Tensor, noise: dict[str, Tensor]
    ) -> tuple[Tensor, Tensor]: ...

    def cql_action_values(
        self, obs: Tensor, next_obs: Tensor, noise: dict[str, Tensor]
    ) -> tuple[Tensor, Tensor, Tensor]: ...
