"""Behaviour cloning: a deterministic MLP policy regressed on the dataset's actions.

Used where a stage needs "the behaviour policy" and no trained policy is given (the model-error
evaluation of Fig. 4 before a DOMAIN policy exists).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from domain_pipe.core.layers import linear_init_
from domain_pipe.data.batch import TransitionBatch


class BCPolicy(nn.Module):
    """a = tanh(MLP(s)). Args: obs_dim, act_dim; hidden width of its two ReLU layers;
    generator for the U(±1/sqrt(fan_in)) initialisation."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int, generator: torch.Generator):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(obs_dim, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, act_dim),
            nn.Tanh(),
        )
        for layer in self.net:
            if isinstance(layer, nn.Linear):
                linear_init_(layer, generator)

    def forward(self, obs: Tensor) -> Tensor:
        return self.net(obs)  # (N, act_dim)


def fit_bc(
    batch: TransitionBatch,
    steps: int,
    generator: torch.Generator,
    hidden: int = 256,
    batch_size: int = 256,
    lr: float = 1e-3,
) -> BCPolicy:
    """Mean-squared-error behaviour cloning for ``steps`` Adam steps on minibatches from
    ``generator``. Returns the policy in eval mode."""
    obs = torch.as_tensor(batch.observations)
    act = torch.as_tensor(batch.actions).clamp(-1.0, 1.0)
    policy = BCPolicy(batch.obs_dim, batch.act_dim, hidden, generator)
    optimizer = torch.optim.Adam(policy.parameters(), lr=lr)
    for _ in range(steps):
        rows = torch.randint(len(obs), (batch_size,), generator=generator)
        loss = (policy(obs[rows]) - act[rows]).square().mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return policy.eval()
