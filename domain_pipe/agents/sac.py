"""The one SAC engine shared by online SAC (dataset generation) and DOMAIN / COMBO / MOPO.

DOMAIN and COMBO differ from plain SAC in small overridable methods of ``SAC``, so a subclass
changes a line of behaviour, not the update:

- ``extra_critic_penalty(batch, q_pred, noise)``: a term added to the critic loss
  (DOMAIN / COMBO: λ·(ω-weighted LSE_k Q − mean offline Q); plain SAC: 0);
- ``draw_noise(batch, generator)``: every random number of one update, drawn before it (plain
  SAC: the two action samples), so ``apply_update`` is a function of its inputs alone — what
  ``torch.compile``, CUDA graphs and ``torch.func.vmap`` over stacked seeds need.

``SAC`` holds the losses of one seed; the update that applies them (critic, actor, α, targets)
is ``SeedStack.update`` (``seed_stack.py``), which runs them for one seed or for a stack of
seeds, so a seed alone and a seed in a stack run the same code.

MOPO overrides nothing here: its penalised reward r − c·uncertainty is computed when the model
rollouts are generated and stored, so the TD target reads it from ``batch["rewards"]``.

An optional ``batch["td_weights"]`` (B,) weights each sample's TD error (H2O's ``--td-weight``).
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict

import numpy as np
import torch
from torch import Tensor, nn

from domain_pipe.agents.networks import TanhGaussianActor, TwinCritic
from domain_pipe.agents.protocols import Metrics
from domain_pipe.agents.sac_config import SACConfig
from domain_pipe.agents.seed_stack import SeedStack, add_seed_dim, seed_slice
from domain_pipe.core.precision import autocast


class Networks(nn.Module):
    """One seed's networks under one module (actor, critic, target_critic, log_alpha; the
    model-based agent adds its discriminator), so that ``SeedStack`` can run the agent's methods
    on a stack of seeds' parameters (``torch.func.functional_call``)."""

    def __init__(self, actor: nn.Module, critic: nn.Module, target_critic: nn.Module) -> None:
        super().__init__()
        self.actor, self.critic, self.target_critic = actor, critic, target_critic


class SAC:
    """Actor, stacked twin critic + target, log α and their three Adam optimisers.

    Args:
        obs_dim, act_dim: sizes of s and a (actions in [-1, 1]).
        config: hyper-parameters.
        generator: RNG for the parameter initialisation (on ``device``).
        device: where the networks live.
        precision: "fp32" or "bf16", the update's forward passes (``core/precision.py``).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        config: SACConfig,
        generator: torch.Generator,
        device: torch.device | str = "cpu",
        precision: str = "fp32",
    ) -> None:
        self.obs_dim, self.act_dim, self.config = obs_dim, act_dim, config
        self.device = torch.device(device)
        self.precision = precision
        autocast(precision, self.device)  # an unknown precision fails here, not mid-run
        self.actor = TanhGaussianActor(
            obs_dim,
            act_dim,
            config.actor_hidden,
            config.log_std_min,
            config.log_std_max,
            generator,
            self.device,
        )
        self.critic = TwinCritic(
            obs_dim, act_dim, config.critic_hidden, config.num_critics, generator, self.device
        )
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.nets = Networks(self.actor, self.critic, self.target_critic)
        self.nets.log_alpha = nn.Parameter(
            torch.tensor(math.log(config.init_alpha), device=self.device)
        )
        self.target_entropy = float(
            -act_dim if config.target_entropy is None else config.target_entropy
        )
        # fused Adam: one kernel per optimiser step for all parameters
        self.actor_optimizer = torch.optim.Adam(
            self.actor.parameters(), lr=config.lr_actor, fused=True
        )
        self.critic_optimizer = torch.optim.Adam(
            self.critic.parameters(), lr=config.lr_critic, fused=True
        )
        self.alpha_optimizer = torch.optim.Adam([self.log_alpha], lr=config.lr_alpha, fused=True)
        self.stack = SeedStack([self])  # this seed alone: S = 1 of the stacked update

    @property
    def sac_config(self) -> SACConfig:
        """The SAC part of the run's config (``config`` itself for plain SAC)."""
        return self.config

    @property
    def log_alpha(self) -> nn.Parameter:
        """log α, a parameter of ``nets`` (so that a stacked update reads each seed's)."""
        return self.nets.log_alpha

    @property
    def alpha(self) -> Tensor:
        """Current temperature α (detached scalar tensor)."""
        return self.log_alpha.detach().exp()

    # ----------------------------------------------------------------------------- hooks
    def backup_rewards(self, batch: dict[str, Tensor]) -> Tensor:
        """Reward used in the TD target. Returns: (B,). Plain SAC: ``batch["rewards"]``."""
        return batch["rewards"]

    def extra_critic_penalty(
        self, batch: dict[str, Tensor], q_pred: Tensor, noise: dict[str, Tensor]
    ) -> tuple[Tensor, Metrics]:
        """Term added to the critic loss (conservative penalty). Plain SAC: 0.

        Args: batch; q_pred (C, B) the critics' Q(s, a) on the batch; noise of ``draw_noise``.
        Returns: scalar penalty, metrics.
        """
        return q_pred.new_zeros(()), {}

    def draw_noise(self, batch: dict[str, Tensor], generator: torch.Generator) -> dict[str, Tensor]:
        """The random numbers of one update on ``batch``, in a fixed order: standard normal
        ``next_action_noise`` (B, a) for a' ~ π(·|s') and ``action_noise`` (B, a) for the actor
        loss's a ~ π(·|s)."""
        shape = (batch["observations"].shape[0], self.act_dim)
        device = batch["observations"].device
        return {
            name: torch.randn(shape, generator=generator, device=device)
            for name in ("next_action_noise", "action_noise")
        }

    # ----------------------------------------------------------------------------- losses
    @torch.no_grad()
    def td_target(self, batch: dict[str, Tensor], noise: dict[str, Tensor]) -> Tensor:
        """y = r + γ(1−d)(min_c Q̄_c(s', a') [− α log π(a'|s')]), a' ~ π(·|s'). Returns: (B,)."""
        next_actions, next_log_prob = self.actor(
            batch["next_observations"], noise=noise["next_action_noise"]
        )  # (B, a), (B,)
        next_q = (
            self.target_critic(batch["next_observations"], next_actions).min(dim=0).values
        )  # (B,)
        if self.sac_config.backup_entropy:
            next_q = next_q - self.alpha * next_log_prob
        not_done = 1.0 - batch["terminals"]  # (B,)
        return self.backup_rewards(batch) + self.sac_config.gamma * not_done * next_q

    def critic_loss(
        self, batch: dict[str, Tensor], noise: dict[str, Tensor]
    ) -> tuple[Tensor, Metrics]:
        """Sum over critics of the (optionally weighted) mean squared TD error, plus the penalty."""
        target = self.td_target(batch, noise)  # (B,)
        q_pred = self.critic(batch["observations"], batch["actions"])  # (C, B)
        squared_error = (q_pred - target).square()  # (C, B)
        if "td_weights" in batch:
            squared_error = squared_error * batch["td_weights"]
        td_loss = squared_error.mean(dim=1).sum()
        penalty, metrics = self.extra_critic_penalty(batch, q_pred, noise)
        metrics = {
            "td_loss": td_loss.detach(),
            "q_mean": q_pred.detach().mean(),
            "target_mean": target.mean(),
            **metrics,
        }
        return td_loss + penalty, metrics

    def actor_loss(
        self, batch: dict[str, Tensor], noise: dict[str, Tensor]
    ) -> tuple[Tensor, Tensor, Metrics]:
        """E[α log π(a|s) − min_c Q_c(s, a)], a ~ π(·|s); the update runs it with the critic's
        parameters frozen (``SeedStack.update``), so gradients reach the actor only.

        Returns: loss, log_prob (B,) detached (for the α loss), metrics.
        """
        actions, log_prob = self.actor(
            batch["observations"], noise=noise["action_noise"]
        )  # (B, a), (B,)
        q_min = self.critic(batch["observations"], actions).min(dim=0).values  # (B,)
        loss = (self.alpha * log_prob - q_min).mean()
        return (
            loss,
            log_prob.detach(),
            {"actor_loss": loss.detach(), "entropy": -log_prob.detach().mean()},
        )

    def alpha_loss(self, log_prob: Tensor) -> Tensor:
        """−E[log α · (log π + target entropy)]. Args: log_prob (B,) detached."""
        return -(self.log_alpha * (log_prob + self.target_entropy)).mean()

    # ----------------------------------------------------------------------------- update
    def update(self, batch: dict[str, Tensor], generator: torch.Generator) -> Metrics:
        """One gradient step on critics, actor and α, then the soft target update.

        Args:
            batch: observations (B, o), actions (B, a), rewards (B,), next_observations (B, o),
                terminals (B,) float; optional td_weights (B,).
            generator: RNG for every action sample in the step (drawn first, ``draw_noise``).

        Returns: detached scalar tensors (no host sync inside).
        """
        return self.apply_update(batch, self.draw_noise(batch, generator))

    def apply_update(self, batch: dict[str, Tensor], noise: dict[str, Tensor]) -> Metrics:
        """``update`` with its random numbers given (``draw_noise``): draws nothing itself. The
        stacked update of this one seed (``SeedStack.update``); the losses' forward passes run
        under the agent's precision, the backward passes not."""
        return seed_slice(self.stack.update(add_seed_dim(batch), add_seed_dim(noise)), 0)

    def compile_update(self) -> None:
        """``torch.compile`` this seed's update (``SeedStack.compile_update``)."""
        self.stack.compile_update()

    @torch.no_grad()
    def soft_update_target(self) -> None:
        """Q̄ ← (1 − τ) Q̄ + τ Q, parameter tensor by parameter tensor (critics are stacked)."""
        for target, source in zip(self.target_critic.parameters(), self.critic.parameters()):
            target.lerp_(source, self.sac_config.tau)

    # ----------------------------------------------------------------------------- acting
    @torch.inference_mode()
    def act(
        self,
        obs: np.ndarray | Tensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> np.ndarray:
        """Policy action(s) for environment interaction.

        Args:
            obs: (o,) or (N, o).
            deterministic: tanh(μ) instead of a sample.
            generator: RNG of the action noise (required unless deterministic).

        Returns: float32 array shaped like ``obs`` with the last dim = act_dim.
        """
        obs_tensor = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        action, _ = self.actor(obs_tensor, generator=generator, deterministic=deterministic)
        return action.cpu().numpy()

    # ----------------------------------------------------------------------------- state
    def state_dict(self) -> dict[str, object]:
        """Networks, optimisers and log α; every value loads with
        ``torch.load(weights_only=True)``."""
        return {
            "config": asdict(self.sac_config),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "target_critic": self.target_critic.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "alpha_optimizer": self.alpha_optimizer.state_dict(),
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore everything saved by ``state_dict()`` (the config is informational)."""
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.target_critic.load_state_dict(state["target_critic"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
