"""The agents' networks: the stacked twin critic and the tanh-Gaussian actor.

The stacked layers (``EnsembleLinear``, ``StackedMLP``) live in ``domain_pipe.core.layers``, shared
with the dynamics ensemble; they are re-exported here.

Every random draw takes an explicit ``torch.Generator``: parameter initialisation (optional,
``None`` falls back to torch's global RNG) and action noise (required when sampling).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from domain_pipe.agents.sac_config import LOG_STD_MAX, LOG_STD_MIN
from domain_pipe.core.layers import StackedMLP, linear_init_

__all__ = ["TanhGaussianActor", "TwinCritic", "tanh_log_det_jacobian"]

_LOG_2 = math.log(2.0)


class _InplaceReLU(nn.ReLU):
    """ReLU writing over the fresh output of the layer before it (whose backward does not read
    it): one allocation less per layer."""

    def __init__(self) -> None:
        super().__init__(inplace=True)


_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


class TwinCritic(nn.Module):
    """``num_critics`` Q-networks Q(s, a) stacked into one StackedMLP (no loop over critics).

    Args:
        obs_dim, act_dim: sizes of s and a.
        hidden_sizes: hidden widths of every critic (paper: (256, 256), ReLU).
        num_critics: 2 for clipped double-Q.
        generator: RNG for the initialisation.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int] = (256, 256),
        num_critics: int = 2,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.num_critics = num_critics
        self.net = StackedMLP(
            num_critics, obs_dim + act_dim, 1, hidden_sizes, _InplaceReLU, generator, device
        )

    def forward(self, obs: Tensor, act: Tensor) -> Tensor:
        """Q-values of every critic.

        Args:
            obs: (*lead, obs_dim); broadcast against ``act``'s leading dims, so (B, 1, o) or
                (B, K, o) with act (B, K, a) both work.
            act: (*lead, act_dim).

        Returns:
            (num_critics, *lead), e.g. (2, B) or (2, B, K).
        """
        lead = obs.shape[:-1]
        if lead != act.shape[:-1]:
            lead = torch.broadcast_shapes(lead, act.shape[:-1])
            obs, act = obs.expand(*lead, obs.shape[-1]), act.expand(*lead, act.shape[-1])
        inputs = torch.cat([obs, act], dim=-1).reshape(
            -1, obs.shape[-1] + act.shape[-1]
        )  # (N, o+a)
        q = self.net(inputs)  # (C, N, 1)
        return q.reshape(self.num_critics, *lead)


def tanh_log_det_jacobian(pre_tanh: Tensor) -> Tensor:
    """log |d tanh(u)/du| = log(1 - tanh(u)^2), computed stably. Args: u (..., A).
    Returns: (..., A)."""
    return 2.0 * (_LOG_2 - pre_tanh - F.softplus(-2.0 * pre_tanh))


class TanhGaussianActor(nn.Module):
    """π(a|s) = tanh(u), u ~ N(μ(s), σ(s)); log σ clamped to [log_std_min, log_std_max].

    Args:
        obs_dim, act_dim: sizes of s and a (actions lie in (-1, 1)).
        hidden_sizes: hidden widths (paper: (256, 256), ReLU).
        log_std_min, log_std_max: clamp range of the pre-tanh log-std.
        generator: RNG for the initialisation.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int] = (256, 256),
        log_std_min: float = LOG_STD_MIN,
        log_std_max: float = LOG_STD_MAX,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.act_dim = act_dim
        self.log_std_min, self.log_std_max = log_std_min, log_std_max
        sizes = [obs_dim, *hidden_sizes]
        layers: list[nn.Module] = []
        for n_in, n_out in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(n_in, n_out, device=device), _InplaceReLU()]
        self.trunk = nn.Sequential(*layers)
        self.head = nn.Linear(sizes[-1], 2 * act_dim, device=device)
        self.reset_parameters(generator)

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """nn.Linear-style init U(±1/sqrt(fan_in)) of every layer, drawn from ``generator``."""
        for module in self.modules():
            if isinstance(module, nn.Linear):
                linear_init_(module, generator)

    def distribution_params(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """Pre-tanh Gaussian parameters (for the AD attack's Jeffreys divergence,
        docs/design.md §9.3).

        Args: obs (*lead, obs_dim). Returns: mean (*lead, A), std (*lead, A).
        """
        mean, log_std = self.head(self.trunk(obs)).float().chunk(2, dim=-1)  # fp32 under autocast
        log_std = log_std.clamp(self.log_std_min, self.log_std_max)
        return mean, log_std.exp()

    def forward(
        self,
        obs: Tensor,
        generator: torch.Generator | None = None,
        deterministic: bool = False,
        noise: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Sample (or take the mode of) the policy, with its log-density.

        Args:
            obs: (*lead, obs_dim).
            generator: RNG of the action noise; required unless ``deterministic`` or ``noise``.
            deterministic: return tanh(μ) (log-prob evaluated at u = μ).
            noise: (*lead, A) standard normal draws to use instead of the generator (an update
                whose random numbers were drawn before it).

        Returns:
            action (*lead, A) in (-1, 1); log_prob (*lead,) of the action under π.
        """
        mean, std = self.distribution_params(obs)  # (*lead, A) each
        if deterministic:
            noise = torch.zeros_like(mean)
        elif noise is None and generator is None:
            raise ValueError("sampling an action needs an explicit torch.Generator or noise")
        elif noise is None:
            noise = torch.randn(
                mean.shape, generator=generator, device=mean.device, dtype=mean.dtype
            )
        pre_tanh = mean + std * noise  # (*lead, A)
        gaussian_log_prob = -0.5 * noise.square() - std.log() - _HALF_LOG_2PI  # (*lead, A)
        log_prob = (gaussian_log_prob - tanh_log_det_jacobian(pre_tanh)).sum(dim=-1)  # (*lead,)
        return torch.tanh(pre_tanh), log_prob
