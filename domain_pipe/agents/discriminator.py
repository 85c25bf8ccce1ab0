"""The pair of discriminators that estimate the dynamics ratio T̂/T (paper Eq. 12–13,
docs/design.md §5.2 step 2–3).

``D_sa(s, a)`` and ``D_sas(s, a, s')`` classify a transition as offline (class 0) or model
(class 1). Each is one hidden layer (ReLU) with ``2·tanh`` output logits. ``D_sas`` is residual,
as in DARC / H2O: ``z_sas = 2·tanh(f_sas(s, a, s')) + z_sa``. By Bayes (Eq. 12)

    ℓ(s, a, s') = log T̂/T = (z_sas,1 − z_sas,0) − (z_sa,1 − z_sa,0)
                = 2·(tanh f_sas,1 − tanh f_sas,0),

so ℓ ∈ [−4, 4] and only ``f_sas`` is needed to evaluate it (``log_ratio`` uses the identity).

Training: cross-entropy of each classifier on the same noisy inputs (N(0, noise_std²) added to s, a
and s'). The residual's ``z_sa`` is detached inside the ``D_sas`` loss, so each network minimises
exactly its own Eq. 13 term and ``D_sa`` is a plain (s, a) classifier.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from domain_pipe.layers import linear_init_

OFFLINE, MODEL = 0, 1  # class indices of the logits


def _one_hidden_mlp(
    in_dim: int, hidden: int, device: torch.device, generator: torch.Generator | None
) -> nn.Sequential:
    """Linear(in, hidden) → ReLU → Linear(hidden, 2), nn.Linear-style init from ``generator``."""
    net = nn.Sequential(
        nn.Linear(in_dim, hidden, device=device), nn.ReLU(), nn.Linear(hidden, 2, device=device)
    )
    for layer in (net[0], net[2]):
        linear_init_(layer, generator)
    return net


class DynamicsDiscriminator(nn.Module):
    """D_sa and residual D_sas with their (shared) Adam optimiser.

    Args:
        obs_dim, act_dim: sizes of s and a.
        hidden: width of the single hidden layer (paper: 256).
        lr: Adam learning rate (paper: 3e-4).
        noise_std: std of the Gaussian input noise during training (0.1).
        generator: RNG for the initialisation.
        device: where the networks live.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: int = 256,
        lr: float = 3e-4,
        noise_std: float = 0.1,
        generator: torch.Generator | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        device = torch.device(device)
        self.noise_std = noise_std
        self.sa_net = _one_hidden_mlp(obs_dim + act_dim, hidden, device, generator)
        self.sas_net = _one_hidden_mlp(2 * obs_dim + act_dim, hidden, device, generator)
        self.optimizer = torch.optim.Adam(self.parameters(), lr=lr, fused=True)

    def logits(self, obs: Tensor, act: Tensor, next_obs: Tensor) -> tuple[Tensor, Tensor]:
        """Class logits over {offline, model}.

        Args: obs (*lead, o), act (*lead, a), next_obs (*lead, o).
        Returns: z_sa (*lead, 2) in [−2, 2]; z_sas (*lead, 2) = 2·tanh(f_sas) + z_sa.
        """
        z_sa = 2.0 * torch.tanh(self.sa_net(torch.cat([obs, act], dim=-1)))  # (*lead, 2)
        residual = 2.0 * torch.tanh(
            self.sas_net(torch.cat([obs, act, next_obs], dim=-1))
        )  # (*lead, 2)
        return z_sa, residual + z_sa

    @torch.no_grad()
    def log_ratio(self, obs: Tensor, act: Tensor, next_obs: Tensor) -> Tensor:
        """ℓ = log T̂(s'|s, a)/T(s'|s, a), without gradient (the z_sa terms cancel exactly).

        Args: obs (*lead, o), act (*lead, a), next_obs (*lead, o).
        Returns: (*lead,) in [−4, 4].
        """
        residual = 2.0 * torch.tanh(
            self.sas_net(torch.cat([obs, act, next_obs], dim=-1))
        )  # (*lead, 2)
        return residual[..., MODEL] - residual[..., OFFLINE]

    def _noisy(
        self, batch: dict[str, Tensor], generator: torch.Generator
    ) -> tuple[Tensor, Tensor, Tensor]:
        """(s, a, s') of ``batch`` plus independent N(0, noise_std²) noise. Returns three (B, ·)."""

        def jitter(x: Tensor) -> Tensor:
            return x + self.noise_std * torch.randn(
                x.shape, generator=generator, device=x.device, dtype=x.dtype
            )

        return (
            jitter(batch["observations"]),
            jitter(batch["actions"]),
            jitter(batch["next_observations"]),
        )

    def loss(
        self, offline: dict[str, Tensor], model: dict[str, Tensor], generator: torch.Generator
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Eq. 13 for both classifiers on noisy inputs (no optimiser step).

        Args:
            offline, model: batches with observations (B, o), actions (B, a),
                next_observations (B, o).
            generator: RNG of the input noise.

        Returns: loss = CE_sa + CE_sas (scalar), metrics (detached scalars: losses, accuracies).
        """
        obs, act, next_obs = (
            torch.cat(pair)
            for pair in zip(self._noisy(offline, generator), self._noisy(model, generator))
        )  # (B0+B1, ·)
        labels = torch.cat(
            [
                torch.full((len(offline["observations"]),), OFFLINE, device=obs.device),
                torch.full((len(model["observations"]),), MODEL, device=obs.device),
            ]
        )  # (B0+B1,)
        z_sa = 2.0 * torch.tanh(self.sa_net(torch.cat([obs, act], dim=-1)))  # (B0+B1, 2)
        z_sas = (
            2.0 * torch.tanh(self.sas_net(torch.cat([obs, act, next_obs], dim=-1))) + z_sa.detach()
        )
        loss_sa, loss_sas = F.cross_entropy(z_sa, labels), F.cross_entropy(z_sas, labels)
        metrics = {
            "disc_loss_sa": loss_sa.detach(),
            "disc_loss_sas": loss_sas.detach(),
            "disc_accuracy_sa": (z_sa.detach().argmax(dim=-1) == labels).float().mean(),
            "disc_accuracy": (z_sas.detach().argmax(dim=-1) == labels).float().mean(),
        }
        return loss_sa + loss_sas, metrics

    def update(
        self, offline: dict[str, Tensor], model: dict[str, Tensor], generator: torch.Generator
    ) -> dict[str, Tensor]:
        """One Adam step on ``loss(offline, model, generator)``. Returns: its detached metrics."""
        loss, metrics = self.loss(offline, model, generator)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return metrics

    def full_state_dict(self) -> dict[str, object]:
        """Networks and optimiser (``torch.load(weights_only=True)``-safe)."""
        return {"networks": self.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_full_state_dict(self, state: dict[str, object]) -> None:
        """Inverse of ``full_state_dict``."""
        self.load_state_dict(state["networks"])
        self.optimizer.load_state_dict(state["optimizer"])
