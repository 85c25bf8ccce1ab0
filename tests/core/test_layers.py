"""``StackedMLP``: S members in one set of batched kernels are S independent networks. This is what
stacked seeds rest on (issue 20): a leading member dimension, and Adam on the stacked tensors
being exactly per-member Adam (it is elementwise, and every member takes every step)."""

from __future__ import annotations

import copy

import torch

from domain_pipe.core.layers import StackedMLP


def _member(stack: StackedMLP, index: int) -> StackedMLP:
    """Member ``index`` of ``stack`` as a one-member StackedMLP of its own."""
    one = copy.deepcopy(stack)
    one.num_members = 1
    for layer, source in zip(one.layers, stack.layers):
        layer.weight = torch.nn.Parameter(source.weight.detach()[index : index + 1].clone())
        layer.bias = torch.nn.Parameter(source.bias.detach()[index : index + 1].clone())
    return one


def test_members_compute_what_each_would_alone() -> None:
    g = torch.Generator().manual_seed(0)
    stack = StackedMLP(3, 5, 2, (16, 16), generator=g)
    x = torch.randn(3, 7, 5, generator=g)  # (S, N, in): a batch per member
    out = stack(x)  # (S, N, out)
    for s in range(3):
        torch.testing.assert_close(out[s : s + 1], _member(stack, s)(x[s : s + 1]))


def test_adam_on_the_stack_is_adam_on_each_member() -> None:
    """Three Adam steps (fused, as the agents use it) on the stacked parameters leave every
    member where torch.optim.Adam on that member alone leaves it, though the members' losses
    differ in scale by 1000x (no state is shared across members: shared moments would move the
    small-loss members by orders of magnitude more than the tolerance). Within float tolerance,
    not bit for bit: a batched matmul of 3 members and one of 1 may take different BLAS kernels
    on another CPU (docs/design.md §10)."""
    g = torch.Generator().manual_seed(1)
    stack = StackedMLP(3, 5, 1, (8,), generator=g)
    alone = [_member(stack, s) for s in range(3)]
    scale = torch.tensor([1.0, 10.0, 1000.0]).view(3, 1, 1)
    optim = torch.optim.Adam(stack.parameters(), lr=1e-2, fused=True)
    optims = [torch.optim.Adam(m.parameters(), lr=1e-2, fused=True) for m in alone]
    for _ in range(3):
        x = torch.randn(3, 16, 5, generator=g)
        optim.zero_grad()
        (scale * stack(x).square()).sum().backward()  # the sum of the members' own losses
        optim.step()
        for s, (member, member_optim) in enumerate(zip(alone, optims)):
            member_optim.zero_grad()
            (scale[s] * member(x[s : s + 1]).square()).sum().backward()
            member_optim.step()
    for s, member in enumerate(alone):
        for stacked, single in zip(stack.layers, member.layers):
            torch.testing.assert_close(
                stacked.weight[s : s + 1], single.weight, rtol=1e-6, atol=1e-7
            )
            torch.testing.assert_close(stacked.bias[s : s + 1], single.bias, rtol=1e-6, atol=1e-7)
