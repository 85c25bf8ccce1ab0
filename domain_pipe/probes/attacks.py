"""Observation attacks at evaluation time (paper §5.5, Fig. 8 c-d): RA and AD.

Both perturb an observation s to s + δ with δ in the box |δ_i| ≤ ε·std_i (std_i: the dataset's
per-dimension observation std), before the policy sees it; the env's true state is untouched.

- **RA** (random attack): δ uniform in the box.
- **AD** (action-distribution attack): the δ in the box that maximises the Jeffreys divergence
  between the policy's pre-tanh Gaussians at s and at s + δ. J has zero gradient at δ = 0, so
  the search starts from a uniform δ, takes ``steps`` Adam steps of lr 0.1 (in units of the box
  half-width, i.e. 0.1·ε·std), projects onto the box after each, and keeps the best δ seen
  (never worse than its random start).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from domain_pipe.agents.networks import TanhGaussianActor
from domain_pipe.probes.attack_config import ATTACKS


def jeffreys(mean_p: Tensor, std_p: Tensor, mean_q: Tensor, std_q: Tensor) -> Tensor:
    """KL(p‖q) + KL(q‖p) of diagonal Gaussians, summed over the last dim.

    = Σ [(σp² − σq²)² + (μp − μq)² (σp² + σq²)] / (2 σp² σq²)
    """
    var_p, var_q = std_p.square(), std_q.square()
    per_dim = ((var_p - var_q).square() + (mean_p - mean_q).square() * (var_p + var_q)) / (
        2 * var_p * var_q
    )
    return per_dim.sum(-1)


def random_delta(half_width: Tensor, shape: torch.Size, generator: torch.Generator) -> Tensor:
    """δ uniform in the box ±half_width: (*shape) with shape[-1] = obs_dim."""
    u = torch.rand(shape, generator=generator, device=half_width.device)
    return (2 * u - 1) * half_width


def adversarial_delta(
    actor: TanhGaussianActor,
    obs: Tensor,
    half_width: Tensor,
    generator: torch.Generator,
    steps: int = 10,
    lr: float = 0.1,
) -> Tensor:
    """The AD perturbation of ``obs`` (B, o): argmax of J over the box, by projected Adam.

    Returns: δ (B, o), each row the best of its random start and its ``steps`` iterates.
    """
    with torch.no_grad():
        mean_clean, std_clean = actor.distribution_params(obs)
    z = (2 * torch.rand(obs.shape, generator=generator, device=obs.device) - 1).requires_grad_()
    optimiser = torch.optim.Adam([z], lr=lr)
    best_z, best_j = z.detach().clone(), torch.full(obs.shape[:-1], -1.0, device=obs.device)
    for step in range(steps + 1):
        mean, std = actor.distribution_params(obs + z * half_width)
        j = jeffreys(mean_clean, std_clean, mean, std)  # (B,)
        with torch.no_grad():
            better = j > best_j
            best_j = torch.where(better, j, best_j)
            best_z[better] = z[better]
        if step == steps:
            break
        (z.grad,) = torch.autograd.grad(-j.sum(), z)  # the actor's weights get no gradient
        optimiser.step()
        with torch.no_grad():
            z.clamp_(-1.0, 1.0)
    return best_z * half_width


class ObservationAttack:
    """Perturbs each observation a policy sees (RA or AD), with its own generator.

    Args:
        attack: none | ra | ad.
        epsilon: the box's half-width in units of the per-dimension std.
        obs_std: (o,) the dataset's observation std.
        generator: RNG of the random δ (RA) and of AD's random starts.
        steps: AD's Adam steps.
    """

    def __init__(
        self,
        attack: str,
        epsilon: float,
        obs_std: np.ndarray,
        actor: TanhGaussianActor,
        generator: torch.Generator,
        steps: int = 10,
    ):
        if attack not in ATTACKS:
            raise ValueError(f"attack must be one of {ATTACKS}, got {attack!r}")
        self.attack, self.actor, self.generator, self.steps = attack, actor, generator, steps
        device = next(actor.parameters()).device
        self.half_width = torch.as_tensor(epsilon * obs_std, dtype=torch.float32, device=device)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The observation the policy sees: (o,) -> (o,)."""
        if self.attack == "none":
            return obs
        x = torch.as_tensor(obs, dtype=torch.float32, device=self.half_width.device)[None]
        if self.attack == "ra":
            delta = random_delta(self.half_width, x.shape, self.generator)
        else:
            delta = adversarial_delta(self.actor, x, self.half_width, self.generator, self.steps)
        return (x + delta)[0].detach().cpu().numpy().astype(obs.dtype)
