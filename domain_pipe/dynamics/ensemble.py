"""The Gaussian dynamics ensemble of docs/design.md §4: E members in one batched network.

Each member maps standardised [s, a] to a diagonal Gaussian over y = [s' − s, r] (reward in the
last column). All members run in one ``torch.baddbmm`` per layer (``domain_pipe.core.layers``'
``EnsembleLinear`` weights [E, in, out]); there is no Python loop over members anywhere.

Loss (MBPO's form, so the weight-decay and bound coefficients keep the scale they were tuned at):
  Σ_members mean_{batch, dims}[(μ − y)² e^{−logvar} + logvar]        (2 × Gaussian NLL − log 2π)
  + logvar_bound_coef · (Σ max_logvar − Σ min_logvar)
  + Σ_layers weight_decay_l · ½‖W_l‖²                                 (weights only, as MBPO)
The log-variance bounds are learnable and shared by the members (one value per output dim, as
in MBPO / mbrl-lib); the soft clamp keeps gradients finite at and beyond them.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from domain_pipe.core.layers import StackedMLP
from domain_pipe.dynamics.ensemble_config import ACTIVATIONS, EnsembleConfig

_ACTIVATIONS: dict[str, type[nn.Module]] = {
    "silu": nn.SiLU,
    "swish": nn.SiLU,
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
}
assert tuple(sorted(_ACTIVATIONS)) == ACTIVATIONS  # the config's names, one module each
_LOG_2PI = math.log(2.0 * math.pi)
_MIN_STD = 1e-12  # scaler: input dims with a smaller std are left unscaled (std := 1)


def soft_bound_logvar(raw: Tensor, max_logvar: Tensor, min_logvar: Tensor) -> Tensor:
    """MBPO's soft clamp: max − softplus(max − raw), then min + softplus(· − min).
    Shapes broadcast."""
    logvar = max_logvar - F.softplus(max_logvar - raw)
    return min_logvar + F.softplus(logvar - min_logvar)


class GaussianEnsemble(nn.Module):
    """E probabilistic MLPs p(s' − s, r | s, a) = N(μ, diag e^{logvar}), batched over members.

    Args:
        obs_dim, act_dim: sizes of s and a.
        config: architecture and loss coefficients.
        generator: RNG of the initialisation (CPU; the model is built on CPU, then moved, so a
            seed gives the same initial weights on every device).
        device: where the model lives.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        config: EnsembleConfig = EnsembleConfig(),
        generator: torch.Generator | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.config = obs_dim, act_dim, config
        self.in_dim, self.out_dim = obs_dim + act_dim, obs_dim + 1
        self.num_members = config.num_members
        self.net = StackedMLP(
            config.num_members,
            self.in_dim,
            2 * self.out_dim,
            config.hidden,
            _ACTIVATIONS[config.activation],
            generator,
        )
        self.max_logvar = nn.Parameter(
            torch.full((1, self.out_dim), config.init_max_logvar)
        )  # (1, out)
        self.min_logvar = nn.Parameter(
            torch.full((1, self.out_dim), config.init_min_logvar)
        )  # (1, out)
        self.register_buffer("input_mean", torch.zeros(self.in_dim))  # (in,)
        self.register_buffer("input_std", torch.ones(self.in_dim))  # (in,)
        self.to(device)

    @property
    def device(self) -> torch.device:
        return self.input_mean.device

    @torch.no_grad()
    def fit_scaler(self, inputs: Tensor) -> None:
        """Set the input standardisation from data. Args: inputs (N, obs_dim + act_dim)."""
        std = inputs.std(
            dim=0, correction=0
        )  # population std, as MBPO's scaler (defined for N = 1)
        self.input_mean.copy_(inputs.mean(dim=0))
        self.input_std.copy_(torch.where(std < _MIN_STD, torch.ones_like(std), std))

    def forward(
        self, obs: Tensor, act: Tensor, members: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """Predicted mean and bounded log-variance of [s' − s, r].

        Args:
            obs: (B, o) shared by all members, or (K, B, o) one batch per member.
            act: (B, a) or (K, B, a), matching ``obs``.
            members: optional (K,) long indices: evaluate only these members (e.g. the elites);
                None = all E members (K = E).

        Returns:
            mean (K, B, o + 1), logvar (K, B, o + 1).
        """
        x = (torch.cat([obs, act], dim=-1) - self.input_mean) / self.input_std  # (B|K, B, in)
        out = self.net(x, members)  # (K, B, 2 out)
        mean, raw_logvar = out.split(self.out_dim, dim=-1)  # (K, B, out) each
        return mean, soft_bound_logvar(raw_logvar, self.max_logvar, self.min_logvar)

    def weight_decay_loss(self) -> Tensor:
        """Σ_l decay_l · ½‖W_l‖² over the weights (not biases) of every layer and member."""
        terms = [
            decay * 0.5 * layer.weight.square().sum()
            for decay, layer in zip(self.config.weight_decay, self.net.layers)
        ]
        return torch.stack(terms).sum()

    def loss(self, obs: Tensor, act: Tensor, target: Tensor) -> tuple[Tensor, Tensor]:
        """Training loss (module docstring) on per-member batches.

        Args:
            obs: (E, B, o) or (B, o); act: (E, B, a) or (B, a); target: (E, B, o + 1) or (B, o + 1).

        Returns:
            total scalar loss; per-member NLL term (E,) (detached), for logging.
        """
        mean, logvar = self(obs, act)  # (E, B, out) each
        nll = ((mean - target).square() * torch.exp(-logvar) + logvar).mean(dim=(1, 2))  # (E,)
        bounds = self.config.logvar_bound_coef * (self.max_logvar.sum() - self.min_logvar.sum())
        return nll.sum() + bounds + self.weight_decay_loss(), nll.detach()

    @torch.no_grad()
    def evaluate(self, obs: Tensor, act: Tensor, target: Tensor) -> tuple[Tensor, Tensor]:
        """Holdout scores of every member on one shared batch.

        Args: obs (B, o), act (B, a), target (B, o + 1).

        Returns:
            mse (E,): mean over batch and dims of (μ − y)²;
            nll (E,): mean per-dimension Gaussian negative log-likelihood (with the ½ log 2π).
        """
        mean, logvar = self(obs, act)  # (E, B, out)
        sq = (mean - target).square()  # (E, B, out)
        nll = 0.5 * (sq * torch.exp(-logvar) + logvar + _LOG_2PI)
        return sq.mean(dim=(1, 2)), nll.mean(dim=(1, 2))


def make_targets(obs: Tensor, rewards: Tensor, next_obs: Tensor) -> Tensor:
    """Regression targets [s' − s, r]. Args: obs (N, o), rewards (N,), next_obs (N, o).
    Returns: (N, o + 1)."""
    return torch.cat([next_obs - obs, rewards.unsqueeze(-1)], dim=-1)
