"""The DOMAIN / COMBO / MOPO agent: SAC plus the method's critic penalty and discriminators.

They share every line but these (configured by ``ModelBasedConfig``):

- **DOMAIN** (``algo="domain"``): discriminators D_sa / D_sas give ℓ = log T̂/T (paper Eqs. 12–13)
  and g(s, a) from m model next states (``omega="kl"``: the Monte-Carlo KL, Eq. 10); the critic
  penalty is λ·(log E_{(s,a)~ω} exp Q − mean offline Q) (Eq. 9, by importance sampling), read
  as one of the ``penalty_readings`` (where ω weighs: ``omega_at``; docs/design.md §5, §6.4).
- **COMBO** (``algo="combo"``): the same penalty with ω = 1/B (no discriminator); as published
  (``PUBLISHED_SETTINGS``) on every row's state, with π(·|s′) actions, the deterministic
  backup and 3 × 256 networks. ``--omega uniform`` gives COMBO's penalty with DOMAIN's settings.
- **MOPO** (``algo="mopo"``): rewards of model transitions are penalised at rollout time
  (``model_based_trainer.collect_rollouts``); no critic penalty, no discriminator.

The reading and the TD weighting are chosen once, when the agent is built; ``train_step`` reads
one step top to bottom. Batch layout of every gradient step: rows ``[0, num_offline)`` are
offline, the rest model data. The training loop lives in ``model_based_trainer.py``.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch
from torch import Tensor

from domain_pipe.agents.checkpoint import atomic_torch_save
from domain_pipe.agents.discriminator import DynamicsDiscriminator
from domain_pipe.agents.model_based_config import ModelBasedConfig
from domain_pipe.agents.penalties import RATIO_CLIP, g_from_log_ratio
from domain_pipe.agents.penalty_readings import TRUE_ERROR, make_reading
from domain_pipe.agents.protocols import Metrics, ModelEnvLike, RolloutPolicy
from domain_pipe.agents.replay import ReplayBuffer
from domain_pipe.agents.sac import SAC
from domain_pipe.agents.sac_config import SACConfig
from domain_pipe.agents.seed_stack import seed_slice
from domain_pipe.store.stage import make_params

# the fields of the penalty's rows a reading reads: (Bp, o), (Bp, a), (Bp, o)
PENALTY_ROW_FIELDS = ("observations", "actions", "next_observations")


def _concat_batches(first: dict[str, Tensor], second: dict[str, Tensor]) -> dict[str, Tensor]:
    """Row-wise concatenation of two batches; a (B,) column only ``second`` has (the oracle's
    ``true_error`` of model rows) is 0 on ``first``'s rows (offline rows: s' is the true one)."""
    joined = {name: torch.cat([first[name], second[name]]) for name in first}
    num_first = first["observations"].shape[0]
    for name in second.keys() - first.keys():
        joined[name] = torch.cat([second[name].new_zeros(num_first), second[name]])
    return joined


class ModelBasedAgent(SAC):
    """SAC plus the method's penalty (``extra_critic_penalty`` hook) and, for DOMAIN, the
    discriminators.

    Args:
        obs_dim, act_dim: sizes of s and a.
        config: the method; ``config.sac`` the SAC part.
        generator: RNG for every initialisation.
        device: where the networks live.
        disc_input_stats: per-dimension (s, a, s') mean and std of the offline data
            (``discriminator_input_stats``), used when ``config.disc_normalize``; ``load``
            passes none (``load_state_dict`` restores them).
        precision: "fp32" or "bf16", the forward passes of every update (``core/precision.py``).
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
        self.config = config  # the run's one config (SAC's part: config.sac, sac_config)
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
                layers=config.disc_layers,
            )
            if config.uses_discriminator
            else None
        )
        self.nets.discriminator = self.discriminator  # stacked with the seed's other networks
        self.reading = make_reading(config)  # where and how the penalty weighs
        self.td_weights = (
            self._ratio_td_weights if config.td_weight == "ratio" else self._no_td_weights
        )

    @property
    def sac_config(self) -> SACConfig:
        """The SAC part of the run's config."""
        return self.config.sac

    # ----------------------------------------------------------------------------- one step
    def train_step(
        self,
        offline_buffer: ReplayBuffer,
        model_buffer: ReplayBuffer,
        model_env: ModelEnvLike,
        generator: torch.Generator,
    ) -> Metrics:
        """One gradient step of docs/design.md §5.2: this seed's ``SeedStack.train_step``.

        Args:
            offline_buffer, model_buffer: sources of the offline and model rows.
            model_env: draws the m next states for g(s, a).
            generator: RNG of every sample in the step.

        Returns: detached scalar metrics.
        """
        return seed_slice(
            self.stack.train_step(offline_buffer, [model_buffer], model_env, [generator]), 0
        )

    def draw_step(
        self,
        offline_buffer: ReplayBuffer,
        model_buffer: ReplayBuffer,
        model_env: ModelEnvLike,
        generator: torch.Generator,
    ) -> dict[str, dict[str, Tensor]]:
        """Every random number of one step, in this order: the batch's rows (``sample_batch``);
        the discriminator's offline and model rows and input noise (DOMAIN); the reading's
        weight draws; SAC's and the penalty's draws (``draw_noise``).

        Returns: {batch, [disc_offline, disc_model, disc_noise,] weight_noise, noise}.
        """
        batch = self.sample_batch(offline_buffer, model_buffer, generator)  # (B, ·)
        draws = {"batch": batch}
        if self.discriminator is not None:
            size = self.config.disc_batch_size
            offline = offline_buffer.sample(size, generator)
            model = model_buffer.sample(size, generator)
            draws.update(
                disc_offline=offline,
                disc_model=model,
                disc_noise=self.discriminator.draw_noise(offline, model, generator),
            )
        num_states = self.sac_config.batch_size - self.penalty_start
        draws["weight_noise"] = self.reading.weight_noise(
            self, num_states, model_env, generator, batch["observations"].device
        )
        draws["noise"] = self.draw_noise(batch, generator)
        return draws

    def sample_batch(
        self, offline_buffer: ReplayBuffer, model_buffer: ReplayBuffer, generator: torch.Generator
    ) -> dict[str, Tensor]:
        """``num_offline`` offline rows, then ``batch_size − num_offline`` model rows.
        Returns: (B, ·) fields."""
        return _concat_batches(
            offline_buffer.sample(self.num_offline, generator),
            model_buffer.sample(self.sac_config.batch_size - self.num_offline, generator),
        )

    @property
    def disc_optimizer(self) -> torch.optim.Optimizer:
        """The discriminators' Adam (``SeedStack.step`` steps it by this name)."""
        return self.discriminator.optimizer

    @torch.no_grad()
    def batch_weights(
        self, batch: dict[str, Tensor], model_env: ModelEnvLike, noise: dict[str, Tensor]
    ) -> tuple[dict[str, Tensor], Metrics]:
        """The reading's weights on the penalty's states (``penalty_start`` on), then the TD
        weights (``td_weights`` (B,) with ``td_weight="ratio"``).

        Args: batch (B, ·); noise: the reading's ``weight_noise``.
        Returns: extra batch entries, their metrics.
        """
        weights, metrics = self.reading.weights(self, self.penalty_rows(batch), model_env, noise)
        td_weights, td_metrics = self.td_weights(batch)
        return {**weights, **td_weights}, {**metrics, **td_metrics}

    def _no_td_weights(self, batch: dict[str, Tensor]) -> tuple[dict[str, Tensor], Metrics]:
        return {}, {}

    def _ratio_td_weights(self, batch: dict[str, Tensor]) -> tuple[dict[str, Tensor], Metrics]:
        """H2O's weights clamp(exp(−ℓ), 1e-45, 1) on the model rows' TD errors, 1 offline.
        Returns: {td_weights (B,)}, {td_weight_mean}."""
        model = slice(self.num_offline, None)
        log_ratio = self.discriminator.log_ratio(
            batch["observations"][model], batch["actions"][model], batch["next_observations"][model]
        )  # (Bm,)
        model_weights = torch.exp(-log_ratio).clamp(*RATIO_CLIP)  # (Bm,)
        td_weights = torch.cat([model_weights.new_ones(self.num_offline), model_weights])  # (B,)
        return {"td_weights": td_weights}, {"td_weight_mean": model_weights.mean()}

    @torch.no_grad()
    def model_error_g(
        self, obs: Tensor, act: Tensor, model_env: ModelEnvLike, noise: dict[str, Tensor]
    ) -> Tensor:
        """g(s, a) of the ω mode from m ensemble next states per pair (Eq. 10).

        Args: obs (N, o), act (N, a); noise: the m next states' draws
            (``model_env.next_state_noise``). Returns: g (N,) > 0.
        """
        m = self.config.kl_samples
        next_obs = model_env.next_states(obs, act, noise)  # (m, N, o)
        log_ratio = self.discriminator.log_ratio(
            obs.expand(m, *obs.shape), act.expand(m, *act.shape), next_obs
        )  # (m, N)
        return g_from_log_ratio(self.config.omega_mode, log_ratio)  # (N,)

    def draw_noise(self, batch: dict[str, Tensor], generator: torch.Generator) -> dict[str, Tensor]:
        """SAC's draws, then the reading's (the penalty actions of ``omega_at="state"`` and
        COMBO; the pairwise readings draw theirs in ``weight_noise``)."""
        noise = super().draw_noise(batch, generator)
        num_states = batch["observations"].shape[0] - self.penalty_start
        noise.update(self.reading.noise(self, num_states, generator, batch["observations"].device))
        return noise

    @property
    def penalty_start(self) -> int:
        """First batch row whose state enters the penalty's LSE: the model rows, or every row
        with ``penalty_states="mix"`` (published COMBO's ρ, real and model states)."""
        return 0 if self.config.penalty_states == "mix" else self.num_offline

    def penalty_rows(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """The rows whose states enter the penalty (``penalty_start`` on): (Bp, ·) each of
        ``PENALTY_ROW_FIELDS``, and the oracle's ``true_error`` (Bp,) where the batch has it."""
        names = (*PENALTY_ROW_FIELDS, TRUE_ERROR) if TRUE_ERROR in batch else PENALTY_ROW_FIELDS
        return {name: batch[name][self.penalty_start :] for name in names}

    # ----------------------------------------------------------------------------- SAC hook
    def extra_critic_penalty(
        self, batch: dict[str, Tensor], q_pred: Tensor, noise: dict[str, Tensor]
    ) -> tuple[Tensor, Metrics]:
        """λ times the reading's penalty (``penalty_readings``), summed over critics; 0 for MOPO.

        Args: batch with the reading's weights; q_pred (C, B) on the batch; noise of
            ``draw_noise``.
        """
        penalty, metrics = self.reading.penalty(
            self, self.penalty_rows(batch), batch, q_pred[:, : self.num_offline], noise
        )
        return self.config.cql_lambda * penalty, metrics

    def penalty_action_noise(
        self, num_states: int, generator: torch.Generator, device: torch.device
    ) -> dict[str, Tensor]:
        """The draws behind ``penalty_actions``, in this order: ``penalty_uniform`` (Bp, K1, a)
        in [0, 1), ``penalty_policy_noise`` (Bp, K2, a) standard normal and, with
        ``num_next_actions`` K3 > 0, ``penalty_next_noise`` (Bp, K3, a) standard normal."""
        config = self.config
        noise = {
            "penalty_uniform": torch.rand(
                (num_states, config.num_random_actions, self.act_dim),
                generator=generator,
                device=device,
            ),
            "penalty_policy_noise": torch.randn(
                (num_states, config.num_policy_actions, self.act_dim),
                generator=generator,
                device=device,
            ),
        }
        if config.num_next_actions:
            noise["penalty_next_noise"] = torch.randn(
                (num_states, config.num_next_actions, self.act_dim),
                generator=generator,
                device=device,
            )
        return noise

    def penalty_actions(
        self, obs: Tensor, next_obs: Tensor, noise: dict[str, Tensor]
    ) -> tuple[Tensor, Tensor]:
        """K1 uniform actions per state, K2 from π(·|s) and K3 from π(·|s′) (COMBO's actions at
        the next state, valued at Q(s, ·) and weighed by their own log π(a|s′)); no gradient.

        Args: obs (Bp, o) and next_obs (Bp, o) of the penalty's rows; noise of
            ``penalty_action_noise``.
        Returns: actions (Bp, K1+K2+K3, a), log_prob_pi (Bp, K2+K3).
        """
        uniform = noise["penalty_uniform"] * 2.0 - 1.0  # (Bp, K1, a)
        policy_actions, log_probs = [uniform], []
        draws = [(obs, noise["penalty_policy_noise"])]
        if "penalty_next_noise" in noise:
            draws.append((next_obs, noise["penalty_next_noise"]))
        with torch.no_grad():
            for states, policy_noise in draws:  # (Bp, o), (Bp, K, a)
                actions, log_prob = self.actor(
                    states.unsqueeze(1).expand(-1, policy_noise.shape[1], -1), noise=policy_noise
                )  # (Bp, K, a), (Bp, K)
                policy_actions.append(actions)
                log_probs.append(log_prob)
        return torch.cat(policy_actions, dim=1), torch.cat(log_probs, dim=1)

    def cql_action_values(
        self, obs: Tensor, next_obs: Tensor, noise: dict[str, Tensor]
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The critics at every ``penalty_actions`` action of each state, in one critic forward.

        Args: obs (Bp, o), next_obs (Bp, o); noise of ``penalty_action_noise``.
        Returns: q_rand (C, Bp, K1), q_pi (C, Bp, K2+K3) at the policy actions, log_prob_pi
            (Bp, K2+K3).
        """
        actions, log_prob_pi = self.penalty_actions(obs, next_obs, noise)
        q = self.critic(obs.unsqueeze(1), actions)  # (C, Bp, K1+K2+K3)
        num_random = self.config.num_random_actions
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
        state.update(obs_dim=self.obs_dim, act_dim=self.act_dim, method_config=asdict(self.config))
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
