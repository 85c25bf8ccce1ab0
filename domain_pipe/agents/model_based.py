"""The DOMAIN / COMBO / MOPO agent: SAC plus the method's critic penalty and discriminators.

They share every line but these (configured by ``ModelBasedConfig``):

- **DOMAIN** (``algo="domain"``): discriminators D_sa / D_sas give ℓ = log T̂/T (paper Eqs. 12–13);
  ω over the model half of the batch from the Monte-Carlo KL g (``omega="kl"``, Eqs. 10–11) or the
  literal ratio (``omega="ratio"``); critic penalty λ·(Σ_i ω_i LSE_k Q(s_i, a_ik) − mean offline
  Q) (Eq. 9 estimated by importance sampling; docs/design.md §5).
- **COMBO** (``algo="combo"``): the same penalty with ω = 1/B (no discriminator).
- **MOPO** (``algo="mopo"``): rewards of model transitions are penalised at rollout time
  (``model_based_trainer.collect_rollouts``); no critic penalty, no discriminator.

Batch layout of every gradient step: rows ``[0, num_offline)`` are offline, the rest model data.
The training loop lives in ``model_based_trainer.py``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Protocol

import torch
from torch import Tensor

from domain_pipe.agents.checkpoint import atomic_torch_save
from domain_pipe.agents.discriminator import DynamicsDiscriminator, sampled_log_ratio
from domain_pipe.agents.model_based_config import ModelBasedConfig
from domain_pipe.agents.penalties import (
    RATIO_CLIP,
    g_from_log_ratio,
    normalized_log_g,
    omega_entropy,
    omega_from_g,
    pairwise_weighted_penalty,
    proposal_log_density,
    uniform_omega,
    weighted_cql_penalty,
)
from domain_pipe.agents.replay import ReplayBuffer
from domain_pipe.agents.sac import SAC, Metrics
from domain_pipe.core.precision import autocast
from domain_pipe.store.stage import make_params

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

    def sample_next_states(
        self, obs: Tensor, act: Tensor, num_samples: int, generator: torch.Generator
    ) -> Tensor:
        """m next states from the ensemble Gaussian: (N, o), (N, a) → (m, N, o)."""

    def model(self, obs: Tensor, act: Tensor) -> tuple[Tensor, Tensor]:
        """Every member's mean and log-variance of [Δs, r]: each (E, N, o+1)."""


def _concat_batches(first: dict[str, Tensor], second: dict[str, Tensor]) -> dict[str, Tensor]:
    """Row-wise concatenation of two batches with the same keys."""
    return {name: torch.cat([first[name], second[name]]) for name in first}


class ModelBasedAgent(SAC):
    """SAC plus the method's penalty (``extra_critic_penalty`` hook) and, for DOMAIN, the
    discriminators.

    Args:
        obs_dim, act_dim: sizes of s and a.
        config: the method; ``config.sac`` the SAC part.
        generator: RNG for every initialisation.
        device: where the networks live.
        precision: "fp32" or "bf16", the forward passes of every update (``core/precision.py``).
        disc_input_stats: per-dimension (s, a, s') mean and std of the offline data
            (``discriminator_input_stats``), used when ``config.disc_normalize``; ``load``
            passes none (``load_state_dict`` restores them).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        config: ModelBasedConfig,
        generator: torch.Generator,
        device: torch.device | str = "cpu",
        disc_input_stats: tuple[Tensor, Tensor] | None = None,
        precision: str = "fp32",
    ) -> None:
        super().__init__(obs_dim, act_dim, config.sac, generator, device, precision)
        self.method = config
        self.num_offline = config.num_offline
        mean, std = disc_input_stats if config.disc_normalize and disc_input_stats else (None, None)
        self.discriminator = (
            DynamicsDiscriminator(
                obs_dim,
                act_dim,
                config.disc_hidden,
                config.disc_lr,
                config.disc_noise,
                generator,
                self.device,
                input_mean=mean,
                input_std=std,
                precision=precision,
            )
            if config.uses_discriminator
            else None
        )

    # ----------------------------------------------------------------------------- one step
    def train_step(
        self,
        offline_buffer: ReplayBuffer,
        model_buffer: ReplayBuffer,
        model_env: ModelEnvLike,
        generator: torch.Generator,
    ) -> Metrics:
        """Discriminator step, ω / TD weights on the model half, then the SAC update (no host sync).

        Args:
            offline_buffer, model_buffer: sources of the offline and model rows.
            model_env: draws the m next states for g(s, a).
            generator: RNG of every sample in the step.

        Returns: detached scalar metrics.
        """
        batch = self.sample_batch(offline_buffer, model_buffer, generator)  # (B, ·)
        metrics: Metrics = {}
        if self.discriminator is not None:
            size = self.method.disc_batch_size
            metrics.update(
                self.discriminator.update(
                    offline_buffer.sample(size, generator),
                    model_buffer.sample(size, generator),
                    generator,
                )
            )
        with autocast(self.precision, self.device):
            weights, weight_metrics = self.batch_weights(batch, model_env, generator)
        batch.update(weights)
        metrics.update(weight_metrics)
        metrics.update(self.update(batch, generator))
        return metrics

    def sample_batch(
        self, offline_buffer: ReplayBuffer, model_buffer: ReplayBuffer, generator: torch.Generator
    ) -> dict[str, Tensor]:
        """``num_offline`` offline rows, then ``batch_size − num_offline`` model rows.
        Returns: (B, ·) fields."""
        return _concat_batches(
            offline_buffer.sample(self.num_offline, generator),
            model_buffer.sample(self.config.batch_size - self.num_offline, generator),
        )

    @torch.no_grad()
    def batch_weights(
        self, batch: dict[str, Tensor], model_env: ModelEnvLike, generator: torch.Generator
    ) -> tuple[dict[str, Tensor], Metrics]:
        """The penalty's weights over its states (``penalty_rows``) and, with
        ``td_weight="ratio"``, td_weights (B,).

        ``omega_at="state"``: ``omega`` (Bp,), g at each stored pair. ``"action"``/``"batch"``:
        the penalty actions are drawn here (the actor is the one the critic step uses) and
        g is evaluated at each of them: ``penalty_actions`` (Bp, K, a), ``penalty_log_prob``
        (Bp, K2), ``penalty_log_g`` (Bp, K).

        Returns: extra batch entries, their metrics.
        """
        start = self.penalty_start
        extra: dict[str, Tensor] = {}
        metrics: Metrics = {}
        if self.method.uses_critic_penalty and self.method.omega_at_mode == "state":
            omega, g = self.model_error_omega(
                batch["observations"][start:], batch["actions"][start:], model_env, generator
            )  # (Bp,), (Bp,) | None
            extra["omega"] = omega
            metrics.update(
                omega_mean=omega.mean(), omega_max=omega.max(), omega_entropy=omega_entropy(omega)
            )
            if g is not None:
                metrics["model_error_mean"] = g.mean()
        elif self.method.uses_critic_penalty:
            weights, g = self.pairwise_weights(batch["observations"][start:], model_env, generator)
            extra.update(weights)
            # ω per pair: ĝ over all of the batch's pairs, summing to 1
            omega = weights["penalty_log_g"].exp().flatten() / g.numel()  # (Bp·K,)
            metrics.update(
                omega_mean=omega.mean(),
                omega_max=omega.max(),
                omega_entropy=omega_entropy(omega),
                model_error_mean=g.mean(),
            )
        if self.method.td_weight == "ratio":
            model_obs = batch["observations"][self.num_offline :]  # (Bm, o)
            model_act = batch["actions"][self.num_offline :]  # (Bm, a)
            log_ratio = self.discriminator.log_ratio(
                model_obs, model_act, batch["next_observations"][self.num_offline :]
            )
            model_weights = torch.exp(-log_ratio).clamp(*RATIO_CLIP)  # (Bm,)
            extra["td_weights"] = torch.cat(
                [model_weights.new_ones(self.num_offline), model_weights]
            )  # (B,)
            metrics["td_weight_mean"] = model_weights.mean()
        return extra, metrics

    @torch.no_grad()
    def model_error_omega(
        self, obs: Tensor, act: Tensor, model_env: ModelEnvLike, generator: torch.Generator
    ) -> tuple[Tensor, Tensor | None]:
        """ω = g / Σ g from m ensemble next states per pair (Eqs. 10–11, docs/design.md §5.2
        step 4); uniform.

        Args: obs (Bm, o), act (Bm, a). Returns: ω (Bm,), g (Bm,) or None when uniform.
        """
        if self.method.omega_mode == "uniform":
            return uniform_omega(obs.shape[0], obs.device), None
        g = self.model_error_g(obs, act, model_env, generator)  # (Bm,)
        return omega_from_g(g), g

    @torch.no_grad()
    def model_error_g(
        self, obs: Tensor, act: Tensor, model_env: ModelEnvLike, generator: torch.Generator
    ) -> Tensor:
        """g(s, a) of the ω mode from m ensemble next states per pair (Eq. 10).

        Args: obs (N, o), act (N, a). Returns: g (N,) > 0.
        """
        log_ratio = sampled_log_ratio(
            self.discriminator, model_env, obs, act, self.method.kl_samples, generator
        )  # (m, N)
        return g_from_log_ratio(self.method.omega_mode, log_ratio)  # (N,)

    @torch.no_grad()
    def pairwise_weights(
        self, obs: Tensor, model_env: ModelEnvLike, generator: torch.Generator
    ) -> tuple[dict[str, Tensor], Tensor]:
        """The penalty actions of each state and log ĝ at every (state, action) pair.

        Args: obs (Bp, o). Returns: {penalty_actions (Bp, K, a), penalty_log_prob (Bp, K2),
            penalty_log_g (Bp, K) with ĝ = g / mean g over the batch's pairs}, g (Bp·K,).
        """
        noise = self.penalty_action_noise(obs.shape[0], generator, obs.device)
        actions, log_prob_pi = self.penalty_actions(obs, noise)  # (Bp, K, a), (Bp, K2)
        num_states, num_actions = actions.shape[:2]
        flat_obs = obs.unsqueeze(1).expand(-1, num_actions, -1).reshape(-1, self.obs_dim)
        g = self.model_error_g(flat_obs, actions.reshape(-1, self.act_dim), model_env, generator)
        log_g = normalized_log_g(g.view(num_states, num_actions))  # (Bp, K)
        weights = {
            "penalty_actions": actions,
            "penalty_log_prob": log_prob_pi,
            "penalty_log_g": log_g,
        }
        return weights, g

    def draw_noise(self, batch: dict[str, Tensor], generator: torch.Generator) -> dict[str, Tensor]:
        """SAC's draws, then the penalty actions' where they are drawn inside the update
        (``omega_at="state"``; the pairwise readings draw theirs with the weights)."""
        noise = super().draw_noise(batch, generator)
        if self.method.uses_critic_penalty and self.method.omega_at_mode == "state":
            num_states = batch["observations"].shape[0] - self.penalty_start
            device = batch["observations"].device
            noise.update(self.penalty_action_noise(num_states, generator, device))
        return noise

    @property
    def penalty_start(self) -> int:
        """First batch row whose state enters the penalty's LSE: the model rows, or every row
        with ``penalty_states="mix"`` (published COMBO's ρ, real and model states)."""
        return 0 if self.method.penalty_states == "mix" else self.num_offline

    # ----------------------------------------------------------------------------- SAC hook
    def extra_critic_penalty(
        self, batch: dict[str, Tensor], q_pred: Tensor, noise: dict[str, Tensor]
    ) -> tuple[Tensor, Metrics]:
        """λ·(Σ_i ω_i LSE_k[Q(s_i, a_ik) − log μ] − mean offline Q), summed over critics;
        0 for MOPO.

        Args: batch with ``omega`` (Bp,) or the pairwise weights; q_pred (C, B) on the batch;
            noise of ``draw_noise`` (the penalty actions' with ``omega_at="state"``).
        """
        if not self.method.uses_critic_penalty:
            return super().extra_critic_penalty(batch, q_pred, noise)
        obs = batch["observations"][self.penalty_start :]  # (Bp, o)
        q_offline = q_pred[:, : self.num_offline]
        if self.method.omega_at_mode == "state":
            q_rand, q_pi, log_prob_pi = self.cql_action_values(obs, noise)
            penalty = weighted_cql_penalty(
                q_rand, q_pi, log_prob_pi, self.act_dim, batch["omega"], q_offline
            )
        else:
            q_actions = self.critic(obs.unsqueeze(1), batch["penalty_actions"])  # (C, Bp, K)
            log_mu = proposal_log_density(
                self.method.num_random_actions, batch["penalty_log_prob"], self.act_dim
            )  # (Bp, K)
            penalty = pairwise_weighted_penalty(
                q_actions, log_mu, batch["penalty_log_g"], q_offline, self.method.omega_at_mode
            )
        return self.method.cql_lambda * penalty, {"penalty": penalty.detach()}

    def penalty_action_noise(
        self, num_states: int, generator: torch.Generator, device: torch.device
    ) -> dict[str, Tensor]:
        """The draws behind ``penalty_actions``: ``penalty_uniform`` (Bp, K1, a) in [0, 1) and
        ``penalty_policy_noise`` (Bp, K2, a) standard normal, in that order."""
        method = self.method
        shape = (num_states, method.num_random_actions, self.act_dim)
        uniform = torch.rand(shape, generator=generator, device=device)
        shape = (num_states, method.num_policy_actions, self.act_dim)
        return {
            "penalty_uniform": uniform,
            "penalty_policy_noise": torch.randn(shape, generator=generator, device=device),
        }

    def penalty_actions(self, obs: Tensor, noise: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """K1 uniform then K2 policy actions per state (no gradient).

        Args: obs (Bp, o); noise of ``penalty_action_noise``.
        Returns: actions (Bp, K1+K2, a), log_prob_pi (Bp, K2).
        """
        uniform = noise["penalty_uniform"] * 2.0 - 1.0  # (Bp, K1, a)
        policy_noise = noise["penalty_policy_noise"]  # (Bp, K2, a)
        with torch.no_grad():
            policy_actions, log_prob_pi = self.actor(
                obs.unsqueeze(1).expand(-1, policy_noise.shape[1], -1), noise=policy_noise
            )
        return torch.cat([uniform, policy_actions], dim=1), log_prob_pi

    def cql_action_values(
        self, obs: Tensor, noise: dict[str, Tensor]
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Both critics at K1 uniform and K2 policy actions per state, in one critic forward.

        Args: obs (Bp, o); noise of ``penalty_action_noise``.
        Returns: q_rand (C, Bp, K1), q_pi (C, Bp, K2), log_prob_pi (Bp, K2).
        """
        actions, log_prob_pi = self.penalty_actions(obs, noise)
        q = self.critic(obs.unsqueeze(1), actions)  # (C, Bp, K1+K2)
        num_random = self.method.num_random_actions
        return q[..., :num_random], q[..., num_random:], log_prob_pi

    # ----------------------------------------------------------------------------- rollouts
    def rollout_policy(self, generator: torch.Generator) -> RolloutPolicy:
        """The current stochastic policy for model rollouts, drawing its noise from
        ``generator``."""

        @torch.no_grad()
        def policy(obs: Tensor) -> Tensor:
            return self.actor(obs, generator)[0]  # (N, a)

        return policy

    # ----------------------------------------------------------------------------- state
    def state_dict(self) -> dict[str, object]:
        """SAC state plus dims, the method config and the discriminators (weights_only-safe)."""
        state = super().state_dict()
        state.update(obs_dim=self.obs_dim, act_dim=self.act_dim, method_config=asdict(self.method))
        if self.discriminator is not None:
            state["discriminator"] = self.discriminator.full_state_dict()
        return state

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore everything saved by ``state_dict()``."""
        super().load_state_dict(state)
        if self.discriminator is not None:
            self.discriminator.load_full_state_dict(state["discriminator"])

    def save(self, path: Path) -> None:
        """Atomically write ``state_dict()`` to ``path``."""
        atomic_torch_save(self.state_dict(), Path(path))

    @classmethod
    def load(cls, path: Path, device: torch.device | str = "cpu") -> ModelBasedAgent:
        """An agent rebuilt from a file written by ``save``."""
        state = torch.load(path, weights_only=True, map_location=device)
        config = make_params(ModelBasedConfig, state["method_config"], "method_config")
        agent = cls(
            int(state["obs_dim"]),
            int(state["act_dim"]),
            config,
            torch.Generator(device=device).manual_seed(0),
            device,
        )
        agent.load_state_dict(state)
        return agent
