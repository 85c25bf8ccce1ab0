"""Layers shared by the agents and the dynamics model (cf. mbrl-lib's ``mbrl/models/util.py``).

- ``linear_init_``: nn.Linear-style init U(±1/sqrt(fan_in)) from an explicit generator;
- ``EnsembleLinear`` / ``StackedMLP``: E independent layers / MLPs with stacked [E, in, out]
  weights, one ``torch.baddbmm`` per layer (critic ensembles, the dynamics ensemble).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import pairwise

import torch
from torch import Tensor, nn


def linear_init_(layer: nn.Module, generator: torch.Generator | None = None) -> None:
    """Re-draw ``layer.weight`` then ``layer.bias`` in place from U(±1/sqrt(layer.in_features)).

    Works for ``nn.Linear`` and ``EnsembleLinear``; ``generator=None`` uses torch's global RNG.
    """
    bound = 1.0 / math.sqrt(layer.in_features)
    with torch.no_grad():
        layer.weight.uniform_(-bound, bound, generator=generator)
        layer.bias.uniform_(-bound, bound, generator=generator)


class EnsembleLinear(nn.Module):
    """E independent affine maps applied in one ``torch.baddbmm``.

    Args:
        num_members: E.
        in_features, out_features: per-member sizes.
        generator: RNG for the nn.Linear-style init U(±1/sqrt(in_features)).
    """

    def __init__(
        self,
        num_members: int,
        in_features: int,
        out_features: int,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.num_members = num_members
        self.in_features, self.out_features = in_features, out_features
        shape = (num_members, in_features, out_features)
        self.weight = nn.Parameter(torch.empty(shape, device=device))  # (E, in, out)
        self.bias = nn.Parameter(torch.empty(num_members, 1, out_features, device=device))
        self.reset_parameters(generator)

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """Re-draw weights and biases like ``nn.Linear`` does, member by member."""
        linear_init_(self, generator)

    def forward(self, x: Tensor, members: Tensor | None = None) -> Tensor:
        """Args: x (K, N, in); members: optional (K,) indices (None: all, K = E).

        Returns: (K, N, out).
        """
        weight, bias = self.weight, self.bias  # (E, in, out), (E, 1, out)
        if members is not None:
            weight, bias = weight[members], bias[members]  # (K, in, out), (K, 1, out)
        return torch.baddbmm(bias, x, weight)

    def extra_repr(self) -> str:
        return f"num_members={self.num_members}, in={self.in_features}, out={self.out_features}"


class StackedMLP(nn.Module):
    """E MLPs with identical shapes, evaluated together (one baddbmm per layer).

    Args:
        num_members: E.
        in_dim, out_dim: input and output sizes of each member.
        hidden_sizes: hidden layer widths, e.g. (256, 256).
        activation: module class applied between layers (ReLU; SiLU for the dynamics ensemble).
        generator: RNG for the initialisation (layers drawn in order, weight then bias).
    """

    def __init__(
        self,
        num_members: int,
        in_dim: int,
        out_dim: int,
        hidden_sizes: Sequence[int],
        activation: type[nn.Module] = nn.ReLU,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.num_members = num_members
        sizes = [in_dim, *hidden_sizes, out_dim]
        self.layers = nn.ModuleList(
            EnsembleLinear(num_members, n_in, n_out, generator, device)
            for n_in, n_out in pairwise(sizes)
        )
        self.activation = activation()

    def forward(self, x: Tensor, members: Tensor | None = None) -> Tensor:
        """Evaluate every member, or only ``members``.

        Args:
            x: (K, N, in) one batch per member, or (N, in) shared by all of them.
            members: optional (K,) long indices of the members to run; None = all (K = E).

        Returns: (K, N, out).
        """
        if x.dim() == 2:
            num = self.num_members if members is None else members.shape[0]
            x = x.unsqueeze(0).expand(num, -1, -1)  # (K, N, in), no copy
        for index, layer in enumerate(self.layers):
            x = layer(x, members)
            if index < len(self.layers) - 1:
                x = self.activation(x)
        return x.float()  # float32 even under bf16 autocast (core/precision.py)
