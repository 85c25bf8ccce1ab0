"""The pair of discriminators that estimate the dynamics ratio T̂/T (paper Eq. 12–13,
docs/design.md §5.2 step 2–3).

``D_sa(s, a)`` and ``D_sas(s, a, s')`` classify a transition as offline (class 0) or model
(class 1). Each is ``layers`` hidden ReLU layers (the paper's Table: one, the default) with
``2·tanh`` output logits. ``D_sas`` is residual, as in DARC / H2O:
``z_sas = 2·tanh(f_sas(s, a, s')) + z_sa``. By Bayes (Eq. 12)

    ℓ(s, a, s') = log T̂/T = (z_sas,1 − z_sas,0) − (z_sa,1 − z_sa,0)
                = 2·(tanh f_sas,1 − tanh f_sas,0),

so ℓ ∈ [−4, 4] and only ``f_sas`` is needed to evaluate it (``log_ratio`` uses the identity).

Training: cross-entropy of each classifier on the same noisy inputs (N(0, noise_std²) added to s, a
and s'). The residual's ``z_sa`` is detached inside the ``D_sas`` loss, so each network minimises
exactly its own Eq. 13 term and ``D_sa`` is a plain (s, a) classifier.

Optional input standardisation (``input_mean`` / ``input_std``, e.g. from
``discriminator_input_stats`` on the offline data): every input is mapped to (x − mean) / std
before the networks, and the training noise becomes ``noise_std · std`` per dimension in raw units,
i.e. ``noise_std`` is measured in standardised units. The stats use the (s, a, s') layout — shape
(2·obs_dim + act_dim,), s then a then s' — and are buffers, saved with ``full_state_dict``. Without
them the discriminator is exactly the un-normalised one (same outputs, same generator draws).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from domain_pipe.core.layers import linear_init_
from domain_pipe.core.precision import autocast

OFFLINE, MODEL = 0, 1  # class indices of the logits
STD_FLOOR = 1e-6  # input stds below this are raised to it (constant dimensions)
_STATS_KEYS = ("input_mean", "input_std")
_NOISY_FIELDS = (("observations", "obs"), ("actions", "act"), ("next_observations", "next_obs"))


def discriminator_input_stats(
    observations: Tensor | np.ndarray,
    actions: Tensor | np.ndarray,
    next_observations: Tensor | np.ndarray,
) -> tuple[Tensor, Tensor]:
    """Per-dimension mean and (population) std of the discriminator inputs over a dataset.

    Args: observations (N, o), actions (N, a), next_observations (N, o) — the offline data.
    Returns: mean, std, each float32 (2·o + a,) in the (s, a, s') layout of
    ``DynamicsDiscriminator``; std is not floored here (the discriminator floors it at
    ``STD_FLOOR``). Computed in float64, returned on the inputs' device (CPU for arrays).
    """
    parts = [torch.as_tensor(x) for x in (observations, actions, next_observations)]
    joint = torch.cat([x.reshape(x.shape[0], -1).to(torch.float64) for x in parts], dim=-1)
    mean = joint.mean(dim=0)  # (2o + a,)
    std = joint.std(dim=0, correction=0)  # (2o + a,)
    return mean.to(torch.float32), std.to(torch.float32)


def hidden_mlp(
    in_dim: int,
    hidden: int,
    layers: int,
    device: torch.device | str = "cpu",
    generator: torch.Generator | None = None,
) -> nn.Sequential:
    """``layers`` × (Linear → ReLU), then Linear(hidden, 2); nn.Linear-style init from
    ``generator``, layer by layer (one layer: Linear(in, hidden) → ReLU → Linear(hidden, 2))."""
    modules: list[nn.Module] = []
    for i in range(layers):
        modules.append(nn.Linear(in_dim if i == 0 else hidden, hidden, device=device))
        modules.append(nn.ReLU(inplace=True))  # over Linear's fresh output: one allocation less
    modules.append(nn.Linear(hidden, 2, device=device))
    for module in modules:
        if isinstance(module, nn.Linear):
            linear_init_(module, generator)
    return nn.Sequential(*modules)


class DynamicsDiscriminator(nn.Module):
    """D_sa and residual D_sas with their (shared) Adam optimiser.

    Args:
        obs_dim, act_dim: sizes of s and a.
        hidden: width of each hidden layer (paper: 256).
        lr: Adam learning rate (paper: 3e-4).
        noise_std: std of the Gaussian input noise during training (0.1); in standardised
            units (noise ``noise_std · input_std`` per raw dimension) when the stats are given.
        generator: RNG for the initialisation.
        device: where the networks live.
        input_mean, input_std: optional (2·obs_dim + act_dim,) per-dimension stats of the inputs
            in the layout (s, a, s') (``discriminator_input_stats``); both or neither. Given, every
            input is standardised, (x − mean) / max(std, 1e-6), before the networks. None: raw
            inputs and absolute noise.
        precision: "fp32" or "bf16", the forward pass of ``update`` (``core/precision.py``).
        layers: hidden layers of each classifier (the paper's Table: 1, the default).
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
        input_mean: Tensor | None = None,
        input_std: Tensor | None = None,
        precision: str = "fp32",
        layers: int = 1,
    ) -> None:
        super().__init__()
        device = torch.device(device)
        self.precision, self._device = precision, device
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.noise_std = noise_std
        self.sa_net = hidden_mlp(obs_dim + act_dim, hidden, layers, device, generator)
        self.sas_net = hidden_mlp(2 * obs_dim + act_dim, hidden, layers, device, generator)
        self.optimizer = torch.optim.Adam(self.parameters(), lr=lr, fused=True)
        self.input_mean: Tensor | None
        self.input_std: Tensor | None
        self.register_buffer("input_mean", None)
        self.register_buffer("input_std", None)
        self.set_input_stats(input_mean, input_std)

    @property
    def normalizes_inputs(self) -> bool:
        """True when inputs are standardised by ``input_mean`` / ``input_std``."""
        return self.input_mean is not None

    def set_input_stats(self, mean: Tensor | None, std: Tensor | None) -> None:
        """Install (or, with None, remove) the per-dimension input stats, shape (2·o + a,).

        ``std`` is floored at ``STD_FLOOR``; both are stored float32 on the networks' device.
        """
        if (mean is None) != (std is None):
            raise ValueError("input_mean and input_std must be given together")
        if mean is None:
            self.input_mean = self.input_std = None
            return
        size = 2 * self.obs_dim + self.act_dim
        device = self.sas_net[0].weight.device
        mean, std = (
            torch.as_tensor(x, dtype=torch.float32).to(device).detach().clone() for x in (mean, std)
        )
        if mean.shape != (size,) or std.shape != (size,):
            raise ValueError(
                f"input_mean and input_std must have shape ({size},) = (2·obs_dim + act_dim,), "
                f"got {tuple(mean.shape)} and {tuple(std.shape)}"
            )
        if not (torch.isfinite(mean).all() and torch.isfinite(std).all()):
            raise ValueError("input_mean and input_std must be finite")
        self.input_mean, self.input_std = mean, std.clamp_min(STD_FLOOR)

    def _standardise(self, x: Tensor) -> Tensor:
        """(x − mean) / std over the leading ``x.shape[-1]`` dims of the (s, a, s') layout;
        ``x`` itself without stats. Args: x (*lead, o+a) or (*lead, 2o+a)."""
        if self.input_mean is None:
            return x
        width = x.shape[-1]
        return (x - self.input_mean[:width]) / self.input_std[:width]

    def _sa_input(self, obs: Tensor, act: Tensor) -> Tensor:
        return self._standardise(torch.cat([obs, act], dim=-1))  # (*lead, o+a)

    def _sas_input(self, obs: Tensor, act: Tensor, next_obs: Tensor) -> Tensor:
        return self._standardise(torch.cat([obs, act, next_obs], dim=-1))  # (*lead, 2o+a)

    def logits(self, obs: Tensor, act: Tensor, next_obs: Tensor) -> tuple[Tensor, Tensor]:
        """Class logits over {offline, model}.

        Args: obs (*lead, o), act (*lead, a), next_obs (*lead, o).
        Returns: z_sa (*lead, 2) in [−2, 2]; z_sas (*lead, 2) = 2·tanh(f_sas) + z_sa.
        """
        z_sa = 2.0 * torch.tanh(self.sa_net(self._sa_input(obs, act)).float())  # (*lead, 2)
        residual = 2.0 * torch.tanh(self.sas_net(self._sas_input(obs, act, next_obs)).float())
        return z_sa, residual + z_sa

    @torch.no_grad()
    def log_ratio(self, obs: Tensor, act: Tensor, next_obs: Tensor) -> Tensor:
        """ℓ = log T̂(s'|s, a)/T(s'|s, a), without gradient (the z_sa terms cancel exactly).

        Args: obs (*lead, o), act (*lead, a), next_obs (*lead, o).
        Returns: (*lead,) in [−4, 4].
        """
        residual = 2.0 * torch.tanh(self.sas_net(self._sas_input(obs, act, next_obs)).float())
        return residual[..., MODEL] - residual[..., OFFLINE]

    def draw_noise(
        self, offline: dict[str, Tensor], model: dict[str, Tensor], generator: torch.Generator
    ) -> dict[str, Tensor]:
        """The standard normals of ``loss``'s input noise, in a fixed order: the offline rows' s,
        a, s', then the model rows'. Returns: ``offline_{obs,act,next_obs}_noise`` and
        ``model_…`` shaped like the rows' fields."""
        noise = {}
        for rows_name, rows in (("offline", offline), ("model", model)):
            for field, short in _NOISY_FIELDS:
                x = rows[field]
                noise[f"{rows_name}_{short}_noise"] = torch.randn(
                    x.shape, generator=generator, device=x.device, dtype=x.dtype
                )
        return noise

    def _noisy(
        self, rows: dict[str, Tensor], noise: dict[str, Tensor], rows_name: str
    ) -> tuple[Tensor, ...]:
        """(s, a, s') of ``rows`` plus the noise scaled to N(0, noise_std²) — per dimension
        N(0, (noise_std·std)²) in raw units with input stats. Returns three (B, ·), raw units."""
        o, a = self.obs_dim, self.act_dim
        scales: tuple[Tensor | float, ...] = (
            (self.noise_std,) * 3
            if self.input_std is None
            else tuple(
                self.noise_std * self.input_std[lo:hi]
                for lo, hi in ((0, o), (o, o + a), (o + a, None))
            )
        )
        return tuple(
            rows[field] + scale * noise[f"{rows_name}_{short}_noise"]
            for (field, short), scale in zip(_NOISY_FIELDS, scales)
        )

    def loss(
        self, offline: dict[str, Tensor], model: dict[str, Tensor], noise: dict[str, Tensor]
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Eq. 13 for both classifiers on noisy inputs (no optimiser step; draws nothing).

        Args:
            offline, model: batches with observations (B, o), actions (B, a),
                next_observations (B, o).
            noise: the input noise's draws (``draw_noise``).

        Returns: loss = CE_sa + CE_sas (scalar), metrics (detached scalars: losses, accuracies).
        """
        obs, act, next_obs = (
            torch.cat(pair)
            for pair in zip(
                self._noisy(offline, noise, "offline"), self._noisy(model, noise, "model")
            )
        )  # (B0+B1, ·)
        labels = torch.cat(
            [
                torch.full((len(offline["observations"]),), OFFLINE, device=obs.device),
                torch.full((len(model["observations"]),), MODEL, device=obs.device),
            ]
        )  # (B0+B1,)
        z_sa = 2.0 * torch.tanh(self.sa_net(self._sa_input(obs, act)).float())  # (B0+B1, 2)
        f_sas = self.sas_net(self._sas_input(obs, act, next_obs)).float()  # (B0+B1, 2)
        z_sas = 2.0 * torch.tanh(f_sas) + z_sa.detach()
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
        """One Adam step on ``loss`` with noise drawn from ``generator`` (a discriminator trained
        on its own, as the diagnostics do; the agent's step goes through ``SeedStack``).
        Returns: the loss's detached metrics."""
        noise = self.draw_noise(offline, model, generator)
        with autocast(self.precision, self._device):
            loss, metrics = self.loss(offline, model, noise)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return metrics

    def full_state_dict(self) -> dict[str, object]:
        """Networks, input stats (buffers ``input_mean`` / ``input_std`` inside ``networks``, only
        when set) and optimiser (``torch.load(weights_only=True)``-safe)."""
        return {"networks": self.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_full_state_dict(self, state: dict[str, object]) -> None:
        """Inverse of ``full_state_dict``. The input stats are the saved ones: a discriminator
        built without stats adopts them (so ``ModelBasedAgent.load`` needs no dataset), and one
        saved without stats loads as raw."""
        networks = state["networks"]
        self.set_input_stats(*(networks.get(key) for key in _STATS_KEYS))  # sets the buffers
        self.load_state_dict(networks)
        self.optimizer.load_state_dict(state["optimizer"])


@torch.no_grad()
def sampled_log_ratio(
    discriminator, model_env, obs: Tensor, act: Tensor, num_samples: int, generator
) -> Tensor:
    """ℓ(s, a, s'_k) at m next states s'_k drawn from the model for every pair (Eq. 10's
    samples): ``model_env.sample_next_states``, then ``discriminator.log_ratio``.

    Args: obs (N, o), act (N, a); num_samples m; generator of the model's draws.
    Returns: (m, N).
    """
    next_obs = model_env.sample_next_states(obs, act, num_samples, generator)  # (m, N, o)
    return discriminator.log_ratio(
        obs.expand(num_samples, *obs.shape), act.expand(num_samples, *act.shape), next_obs
    )
