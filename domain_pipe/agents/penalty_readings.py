"""The readings of the conservative penalty, one small object each, chosen once when the agent is
built (``make_reading``), so that the update itself has no mode branches (docs/design.md §5.2
step 5, §6.4):

- ``RewardPenalty`` (MOPO): no critic term; its penalty is on the model rewards, at rollout time.
- ``UniformAtState`` (COMBO, or DOMAIN with ``omega="uniform"``): Σ_i ω_i LSE_k Q(s_i, a_ik)
  with ω = 1/B, minus the mean offline Q.
- ``OmegaAtState``: the same sum with ω_i = g_i / Σ g from the stored pair (s_i, a_i).
- ``OracleAtState`` (``omega="oracle"``): the same sum with g_i the simulator's true error of
  the stored pair, computed at rollout time and stored with it (``agents/oracle.py``).
- ``OmegaAtPairs``: g at every penalty action, inside each state's LSE (``at="action"``), in
  one LSE over all of the batch's pairs (``at="batch"``, Eq. 9 read literally), or factored into
  a weight per state and one per action within it (``at="factored"``).
- ``UniformAtPairs``: the same with ĝ ≡ 1 (``omega="uniform"``), each pair reading's control.

Every reading reports ``penalty_states_effective`` (how many model states the penalty's gradient
on Q reaches) and, where there is a g, ``g_floor_share`` (pairs at the clip's floor).

Each reading has four methods. Two draw, before the step, in this order around SAC's draws
(the order pinned by ``tests/agents/test_update_reference.py``): ``weight_noise`` (before SAC's:
the draws of ``weights``) and ``noise`` (after SAC's: the penalty actions' draws of
``penalty``). Two compute, from those draws alone: ``weights`` (no gradient: ω and whatever the
penalty needs from the model and the discriminator) and ``penalty`` (the term, λ not applied, and
its diagnostics).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from domain_pipe.agents.penalties import (
    KL_CLIP,
    PAIR_READINGS,
    effective_states,
    normalized_log_g,
    omega_entropy,
    omega_from_g,
    pairwise_weighted_penalty,
    proposal_log_density,
    uniform_omega,
    weighted_cql_penalty,
)
from domain_pipe.agents.protocols import Metrics

TRUE_ERROR = "true_error"  # the oracle's column of the batch (agents/oracle.py; no torch import)

if TYPE_CHECKING:
    from domain_pipe.agents.model_based_config import ModelBasedConfig
    from domain_pipe.agents.protocols import AgentLike, ModelEnvLike


class PenaltyReading:
    """What every reading answers; this base adds no critic term (the subclasses override)."""

    def weight_noise(
        self,
        agent: AgentLike,
        num_states: int,
        model_env: ModelEnvLike,
        generator: torch.Generator,
        device: torch.device,
    ) -> dict[str, Tensor]:
        """The draws ``weights`` uses (none here). Returns: {}."""
        return {}

    def weights(
        self,
        agent: AgentLike,
        rows: dict[str, Tensor],
        model_env: ModelEnvLike,
        noise: dict[str, Tensor],
    ) -> tuple[dict[str, Tensor], Metrics]:
        """Nothing to weigh. Args: rows: the penalty's rows (``agent.penalty_rows``).
        Returns: {}, {}."""
        return {}, {}

    def noise(
        self, agent: AgentLike, num_states: int, generator: torch.Generator, device
    ) -> dict[str, Tensor]:
        """No penalty actions. Returns: {}."""
        return {}

    def penalty(
        self,
        agent: AgentLike,
        rows: dict[str, Tensor],
        batch: dict[str, Tensor],
        q_offline: Tensor,
        noise: dict[str, Tensor],
    ) -> tuple[Tensor, Metrics]:
        """0, and no diagnostics. Args: rows: the penalty's rows; batch: the step's batch with
        ``weights``' entries; q_offline (C, B_off); noise of ``noise``."""
        return q_offline.new_zeros(()), {}


class RewardPenalty(PenaltyReading):
    """MOPO: the critic loss is SAC's; r − c·max ‖σ‖ is stored with each model transition."""


class UniformAtState(PenaltyReading):
    """COMBO's penalty: ω = 1/B over the penalty's states, K1 uniform + K2 π(·|s) (+ K3 π(·|s′))
    actions each, drawn before the update with SAC's draws."""

    def omega(
        self,
        agent: AgentLike,
        rows: dict[str, Tensor],
        model_env: ModelEnvLike,
        noise: dict[str, Tensor],
    ) -> tuple[Tensor, Tensor | None]:
        """ω over the penalty's states (rows (Bp, ·)). Returns: ω (Bp,), g None."""
        states = rows["observations"]
        return uniform_omega(states.shape[0], states.device), None

    @torch.no_grad()
    def weights(self, agent, rows, model_env, noise):
        """``omega`` (Bp,) and its diagnostics (mean, max, entropy; g's mean where there is g)."""
        omega, g = self.omega(agent, rows, model_env, noise)
        return {"omega": omega}, omega_metrics(omega, g)

    def noise(self, agent, num_states, generator, device):
        """The penalty actions' draws (``penalty_action_noise``)."""
        return agent.penalty_action_noise(num_states, generator, device)

    def penalty(self, agent, rows, batch, q_offline, noise):
        """Σ_c [Σ_i ω_i LSE_k(Q_c(s_i, a_ik) − log μ) − mean offline Q_c]
        (``weighted_cql_penalty``)."""
        q_rand, q_pi, log_prob_pi = agent.cql_action_values(
            rows["observations"], rows["next_observations"], noise
        )
        value = weighted_cql_penalty(
            q_rand, q_pi, log_prob_pi, agent.act_dim, batch["omega"], q_offline
        )
        return value, {"penalty": value.detach(), **shares_metrics(batch["omega"])}


class OmegaAtState(UniformAtState):
    """ω_i = g(s_i, a_i) / Σ g from the stored pairs (Eqs. 10–11); the rest is COMBO's."""

    def weight_noise(self, agent, num_states, model_env, generator, device):
        """The draws of g's ``kl_samples`` next states at the Bp stored pairs."""
        return model_env.next_state_noise(num_states, agent.config.kl_samples, generator)

    def omega(self, agent, rows, model_env, noise):
        """Returns: ω (Bp,), g (Bp,) from ``kl_samples`` model next states per pair."""
        g = agent.model_error_g(rows["observations"], rows["actions"], model_env, noise)  # (Bp,)
        return omega_from_g(g), g


class OracleAtState(UniformAtState):
    """ω_i = g_i / Σ g with g_i the stored pair's true error ‖ŝ' − s'‖₂ (the model buffer's
    ``true_error`` column; 0 on offline rows, whose s' is the true one): DOMAIN's state reading
    with a perfect error signal. No draws, no discriminator."""

    def omega(self, agent, rows, model_env, noise):
        """Returns: ω (Bp,), g (Bp,) the rows' stored true errors."""
        g = rows[TRUE_ERROR]  # (Bp,)
        return omega_from_g(g), g


class OmegaAtPairs(PenaltyReading):
    """g at every penalty action (K per state, drawn here, where g needs them), normalised over
    the batch's pairs; ``at`` is "action" (per-state LSE), "batch" (one LSE over all pairs) or
    "factored" (ĝ's mass per state weighs its LSE, its shape within the state the actions)."""

    def __init__(self, at: str) -> None:
        if at not in PAIR_READINGS:
            raise ValueError(f"{type(self).__name__} weighs at one of {PAIR_READINGS}, got {at!r}")
        self.at = at

    def weight_noise(self, agent, num_states, model_env, generator, device):
        """The penalty actions' draws (``penalty_action_noise``), then those of g's
        ``kl_samples`` next states at the Bp·K pairs."""
        noise = agent.penalty_action_noise(num_states, generator, device)
        num_pairs = num_states * agent.config.num_penalty_actions
        return {
            **noise,
            **model_env.next_state_noise(num_pairs, agent.config.kl_samples, generator),
        }

    def pair_log_g(
        self, agent, states, penalty_actions, model_env, noise
    ) -> tuple[Tensor, Tensor | None]:
        """log ĝ at each (state, penalty action) pair, and g itself.

        Returns: log ĝ (Bp, K) (``normalized_log_g``), g (Bp·K,).
        """
        num_states, num_actions = penalty_actions.shape[:2]
        flat_states = states.unsqueeze(1).expand(-1, num_actions, -1).reshape(-1, agent.obs_dim)
        flat_actions = penalty_actions.reshape(-1, agent.act_dim)
        g = agent.model_error_g(flat_states, flat_actions, model_env, noise)  # (Bp·K,)
        return normalized_log_g(g.view(num_states, num_actions)), g

    @torch.no_grad()
    def weights(self, agent, rows, model_env, noise):
        """``penalty_actions`` (Bp, K, a), ``penalty_log_prob`` (Bp, K2+K3), ``penalty_log_g``
        (Bp, K), and ω's diagnostics over the pairs (ĝ / #pairs, summing to 1)."""
        states = rows["observations"]  # (Bp, o)
        penalty_actions, log_prob_pi = agent.penalty_actions(
            states, rows["next_observations"], noise
        )  # (Bp, K, a), (Bp, K2+K3)
        log_g, g = self.pair_log_g(agent, states, penalty_actions, model_env, noise)
        omega = log_g.exp().flatten() / log_g.numel()  # (Bp·K,)
        weights = {
            "penalty_actions": penalty_actions,
            "penalty_log_prob": log_prob_pi,
            "penalty_log_g": log_g,
        }
        return weights, omega_metrics(omega, g)

    def penalty(self, agent, rows, batch, q_offline, noise):
        """``pairwise_weighted_penalty`` at the actions ``weights`` drew."""
        states = rows["observations"]  # (Bp, o)
        q_actions = agent.critic(states.unsqueeze(1), batch["penalty_actions"])  # (C, Bp, K)
        log_mu = proposal_log_density(
            agent.config.num_random_actions, batch["penalty_log_prob"], agent.act_dim
        )  # (Bp, K)
        value, shares = pairwise_weighted_penalty(
            q_actions, log_mu, batch["penalty_log_g"], q_offline, self.at
        )
        return value, {"penalty": value.detach(), **shares_metrics(shares)}


class UniformAtPairs(OmegaAtPairs):
    """The control of a pair reading: the same penalty with ĝ ≡ 1 (``--omega uniform``), no
    discriminator and no g draws; "action" and "factored" are then COMBO's penalty, "batch" the
    batch-wide LSE without ω."""

    def weight_noise(self, agent, num_states, model_env, generator, device):
        """The penalty actions' draws only."""
        return agent.penalty_action_noise(num_states, generator, device)

    def pair_log_g(self, agent, states, penalty_actions, model_env, noise) -> tuple[Tensor, None]:
        """No g: log ĝ = 0 at every pair (each weighs the same). Returns: zeros (Bp, K), None."""
        return penalty_actions.new_zeros(penalty_actions.shape[:2]), None


def omega_metrics(omega: Tensor, g: Tensor | None) -> Metrics:
    """ω's mean, max and entropy (nats); where there is a g, its mean and the share of pairs
    whose g sits at the clip's floor (1e-45: the estimate said T̂ is no worse than T there)."""
    metrics = {
        "omega_mean": omega.mean(),
        "omega_max": omega.max(),
        "omega_entropy": omega_entropy(omega),
    }
    if g is not None:
        metrics["model_error_mean"] = g.mean()
        metrics["g_floor_share"] = (g <= KL_CLIP[0]).float().mean()
    return metrics


def shares_metrics(shares: Tensor) -> Metrics:
    """``penalty_states_effective``: how many of the batch's model states the penalty's
    gradient on Q goes to (``effective_states`` of each state's share)."""
    return {"penalty_states_effective": effective_states(shares)}


def make_reading(config: ModelBasedConfig) -> PenaltyReading:
    """The reading a config asks for (its resolved ``omega_mode`` and ``omega_at_mode``)."""
    if not config.uses_critic_penalty:
        return RewardPenalty()
    uniform = config.omega_mode == "uniform"
    if config.uses_oracle:  # the config allows only the state reading
        return OracleAtState()
    if config.omega_at_mode == "state":
        return UniformAtState() if uniform else OmegaAtState()
    return (UniformAtPairs if uniform else OmegaAtPairs)(config.omega_at_mode)
