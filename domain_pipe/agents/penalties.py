"""Pure functions for DOMAIN / COMBO / MOPO: model-error weights ω, the ω-weighted CQL penalty and
MOPO's reward penalty (docs/design.md §5.2 steps 4–5 and the baselines).

Conventions fixed here:

- ``weighted_cql_penalty`` *sums* over the critics, like the TD loss in ``SAC.critic_loss``
  (mean over the batch, sum over critics), so λ trades off the same quantities for every critic.
- The importance-sampled log-sum-exp is ``log mean_k exp(Q(s, a_k) − log μ(a_k|s))`` — CQL's
  estimate of ``log ∫ exp Q(s, a) da`` from 10 uniform + 10 policy actions, each divided by the
  density of the proposal it came from. CQL's code uses ``logsumexp`` without the ``−log K``
  (K = 20); we subtract it so the value estimates the integral. It is a constant: no gradient
  changes, the reported penalty is just log 20 ≈ 3.0 smaller.
- ``mopo_reward`` takes ‖σ‖₂ over the *full* output (next-state deltas and reward), as MOPO's code
  does (``np.linalg.norm(model_stds, axis=2)``), maximised over the members it is given.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

KL_CLIP = (
    1e-45,
    10.0,
)  # paper Table 1 "KL divergence clipping range" (1e-45 is a float32 denormal)
RATIO_CLIP = (1e-45, 1.0)  # paper Table 1 "dynamics ratio clipping range"
_UNIFORM_LOG_DENSITY_PER_DIM = math.log(0.5)  # U(-1, 1) density per action dimension


def kl_weights(log_ratio_samples: Tensor) -> Tensor:
    """Monte-Carlo KL(T̂‖T) per pair: g = clamp(mean_k ℓ(s, a, s'_k), 1e-45, 10) ("kl" mode).

    Args: log_ratio_samples (m, B): ℓ = log T̂/T at m next states s'_k ~ T̂(·|s, a).
    Returns: g (B,) > 0.
    """
    return log_ratio_samples.mean(dim=0).clamp(*KL_CLIP)  # (B,)


def ratio_weights(log_ratio_samples: Tensor) -> Tensor:
    """The paper's literal Eq. 10 reading: g = mean_k clamp(exp ℓ_k, 1e-45, 1) ("ratio" mode).

    Args: log_ratio_samples (m, B). Returns: g (B,) in [1e-45, 1].
    """
    return log_ratio_samples.exp().clamp(*RATIO_CLIP).mean(dim=0)  # (B,)


def omega_from_g(g: Tensor) -> Tensor:
    """Sampling distribution over the batch, ω = g / Σ g (detached, Eq. 11).

    A sum that underflows to 0 (denormals flushed) falls back to uniform instead of NaN.

    Args: g (B,) ≥ 0. Returns: ω (B,), sums to 1.
    """
    g = g.detach()
    total = g.sum()
    uniform = torch.full_like(g, 1.0 / g.shape[0])
    return torch.where(total > 0, g / total, uniform)  # (B,); denormal sums divide exactly


def uniform_omega(
    batch_size: int, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32
) -> Tensor:
    """ω = 1/B for every state: the ω-weighted penalty becomes exactly COMBO's mean.
    Returns (B,)."""
    return torch.full((batch_size,), 1.0 / batch_size, device=device, dtype=dtype)


def omega_entropy(omega: Tensor) -> Tensor:
    """−Σ ω log ω in nats (log B for uniform ω). Args: omega (B,). Returns: scalar."""
    return -torch.special.xlogy(omega, omega).sum()


def importance_sampled_lse(
    q_rand: Tensor, q_pi: Tensor, log_prob_pi: Tensor, act_dim: int
) -> Tensor:
    """log mean_k exp(Q(s, a_k) − log μ(a_k|s)) over uniform and policy actions (temperature 1).

    Args:
        q_rand: (C, B, K1) Q at K1 uniform actions in [-1, 1]^A (log μ = A·log 0.5).
        q_pi: (C, B, K2) Q at K2 policy actions.
        log_prob_pi: (B, K2) log π of those actions (treated as constants).
        act_dim: A.

    Returns: (C, B) estimate of log ∫ exp Q(s, a) da.
    """
    uniform_log_density = act_dim * _UNIFORM_LOG_DENSITY_PER_DIM
    weighted = torch.cat(
        [q_rand - uniform_log_density, q_pi - log_prob_pi.detach()], dim=-1
    )  # (C, B, K1+K2)
    return torch.logsumexp(weighted, dim=-1) - math.log(weighted.shape[-1])  # (C, B)


def weighted_cql_penalty(
    q_rand: Tensor,
    q_pi: Tensor,
    log_prob_pi: Tensor,
    act_dim: int,
    omega: Tensor,
    q_offline: Tensor,
) -> Tensor:
    """Σ_c [ Σ_i ω_i · LSE_k(Q_c(s_i, a_ik) − log μ) − mean_j Q_c(s_j, a_j) ] (λ not applied).

    Args:
        q_rand: (C, B, K1) critics at uniform actions on the B model states.
        q_pi: (C, B, K2) critics at policy actions on the same states.
        log_prob_pi: (B, K2) log π of the policy actions.
        act_dim: A.
        omega: (B,) weights summing to 1 (uniform → COMBO).
        q_offline: (C, B') critics at the offline (s, a) pairs.

    Returns: scalar, summed over the C critics.
    """
    lse = importance_sampled_lse(q_rand, q_pi, log_prob_pi, act_dim)  # (C, B)
    pushed_down = (lse * omega.detach()).sum(dim=-1)  # (C,)
    pushed_up = q_offline.mean(dim=-1)  # (C,)
    return (pushed_down - pushed_up).sum()


def mopo_uncertainty(logvar_members: Tensor) -> Tensor:
    """max over members of ‖σ‖₂, σ = exp(logvar / 2) over the full output [Δs, r].

    Args: logvar_members (M, N, o+1). Returns: (N,).
    """
    return (0.5 * logvar_members).exp().norm(dim=-1).amax(dim=0)  # (N,)


def mopo_reward(reward: Tensor, logvar_members: Tensor, penalty_coef: float) -> Tensor:
    """MOPO's penalised reward r̃ = r − c · max_members ‖σ‖₂.

    Args: reward (N,); logvar_members (M, N, o+1) of the members to maximise over (the elites);
        penalty_coef c.
    Returns: (N,).
    """
    return reward - penalty_coef * mopo_uncertainty(logvar_members)
