"""Shapes and exactness of the batched networks and the shared layers
(``domain_pipe.core.layers``)."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn
from torch.distributions import Normal, TanhTransform, TransformedDistribution

from domain_pipe.agents.networks import TanhGaussianActor, TwinCritic
from domain_pipe.core.layers import EnsembleLinear, StackedMLP, linear_init_


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_ensemble_linear_equals_per_member_affine() -> None:
    layer = EnsembleLinear(3, 5, 4, generator=_gen())
    x = torch.randn(3, 7, 5, generator=_gen(1))
    out = layer(x)  # (3, 7, 4)
    assert out.shape == (3, 7, 4)
    for member in range(3):
        expected = x[member] @ layer.weight[member] + layer.bias[member]
        torch.testing.assert_close(out[member], expected)


def test_init_is_deterministic_given_generator() -> None:
    a, b = (
        StackedMLP(2, 6, 1, (8, 8), generator=_gen(3)),
        StackedMLP(2, 6, 1, (8, 8), generator=_gen(3)),
    )
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
    bound = 1 / math.sqrt(6)
    assert a.layers[0].weight.abs().max() <= bound


def test_stacked_mlp_shared_and_per_member_inputs() -> None:
    mlp = StackedMLP(4, 6, 2, (8,), generator=_gen())
    x = torch.randn(10, 6, generator=_gen(1))
    shared = mlp(x)  # (4, 10, 2)
    per_member = mlp(x.expand(4, 10, 6).contiguous())
    assert shared.shape == (4, 10, 2)
    torch.testing.assert_close(shared, per_member)


def test_stacked_mlp_members_subset_equals_rows_of_the_full_output() -> None:
    mlp = StackedMLP(4, 6, 2, (8, 8), activation=nn.SiLU, generator=_gen())
    x = torch.randn(10, 6, generator=_gen(1))
    members = torch.tensor([3, 1])
    torch.testing.assert_close(mlp(x, members), mlp(x)[members], rtol=0, atol=0)
    per_member = torch.randn(2, 10, 6, generator=_gen(2))
    torch.testing.assert_close(
        mlp(per_member, members), torch.stack([mlp(per_member[i])[m] for i, m in enumerate([3, 1])])
    )


def test_linear_init_is_nn_linear_style_and_generator_driven() -> None:
    layer, twin = nn.Linear(7, 3), nn.Linear(7, 3)
    linear_init_(layer, _gen(4))
    linear_init_(twin, _gen(4))
    assert torch.equal(layer.weight, twin.weight) and torch.equal(layer.bias, twin.bias)
    bound = 1 / math.sqrt(7)
    assert layer.weight.abs().max() <= bound and layer.bias.abs().max() <= bound
    draws = torch.empty(3 * 7 + 3).uniform_(-bound, bound, generator=_gen(4))
    assert torch.equal(torch.cat([layer.weight.flatten(), layer.bias]), draws)  # weight, then bias


def _separate_critic(critic: TwinCritic, index: int) -> nn.Sequential:
    """An ordinary nn.Sequential holding critic ``index``'s weights."""
    linears = []
    for layer in critic.net.layers:
        linear = nn.Linear(layer.in_features, layer.out_features)
        with torch.no_grad():
            linear.weight.copy_(layer.weight[index].T)
            linear.bias.copy_(layer.bias[index, 0])
        linears += [linear, nn.ReLU()]
    return nn.Sequential(*linears[:-1])


def test_twin_critic_equals_two_separate_mlps() -> None:
    critic = TwinCritic(5, 3, (16, 16), generator=_gen())
    obs, act = torch.randn(9, 5, generator=_gen(1)), torch.randn(9, 3, generator=_gen(2))
    q = critic(obs, act)  # (2, 9)
    assert q.shape == (2, 9)
    for index in range(2):
        expected = _separate_critic(critic, index)(torch.cat([obs, act], -1)).squeeze(-1)
        torch.testing.assert_close(q[index], expected)


def test_twin_critic_sample_dimension_and_broadcast() -> None:
    critic = TwinCritic(5, 3, (16, 16), generator=_gen())
    obs = torch.randn(4, 5, generator=_gen(1))
    act = torch.randn(4, 6, 3, generator=_gen(2))
    q_broadcast = critic(obs.unsqueeze(1), act)  # (2, 4, 6)
    q_full = critic(obs.unsqueeze(1).expand(4, 6, 5), act)
    assert q_broadcast.shape == (2, 4, 6)
    torch.testing.assert_close(q_broadcast, q_full)
    torch.testing.assert_close(q_full[:, 2, 3], critic(obs[2:3], act[2, 3:4])[:, 0])


def test_actor_log_prob_matches_transformed_distribution() -> None:
    actor = TanhGaussianActor(6, 3, (32, 32), generator=_gen())
    obs = torch.randn(50, 6, generator=_gen(1))
    action, log_prob = actor(obs, generator=_gen(2))
    mean, std = actor.distribution_params(obs)
    reference = TransformedDistribution(Normal(mean.double(), std.double()), [TanhTransform()])
    expected = reference.log_prob(action.double()).sum(-1)
    torch.testing.assert_close(log_prob.double(), expected, rtol=1e-4, atol=1e-3)


def test_actor_log_prob_matches_brute_force_change_of_variables() -> None:
    actor = TanhGaussianActor(4, 2, (16,), generator=_gen())
    obs = torch.randn(20, 4, generator=_gen(1))
    noise_rng = _gen(5)
    action, log_prob = actor(obs, generator=noise_rng)
    mean, std = actor.distribution_params(obs)
    pre_tanh = mean + std * torch.randn(mean.shape, generator=_gen(5))  # the same noise
    torch.testing.assert_close(action, torch.tanh(pre_tanh))
    brute = Normal(mean, std).log_prob(pre_tanh) - torch.log(1 - torch.tanh(pre_tanh) ** 2)
    torch.testing.assert_close(log_prob, brute.sum(-1), rtol=1e-5, atol=1e-4)


def test_actor_deterministic_and_shapes() -> None:
    actor = TanhGaussianActor(6, 3, (32,), generator=_gen())
    obs = torch.randn(4, 7, 6, generator=_gen(1))
    action, log_prob = actor(obs, deterministic=True)
    assert action.shape == (4, 7, 3) and log_prob.shape == (4, 7)
    torch.testing.assert_close(action, torch.tanh(actor.distribution_params(obs)[0]))
    a1, _ = actor(obs, generator=_gen(9))
    a2, _ = actor(obs, generator=_gen(9))
    assert torch.equal(a1, a2) and a1.abs().max() < 1


def test_actor_requires_generator_and_clamps_log_std() -> None:
    actor = TanhGaussianActor(2, 1, (8,), log_std_min=-1.0, log_std_max=0.5, generator=_gen())
    with pytest.raises(ValueError, match="Generator"):
        actor(torch.zeros(3, 2))
    with torch.no_grad():
        actor.head.bias[1] = 100.0
    _, std = actor.distribution_params(torch.zeros(3, 2))
    torch.testing.assert_close(std, torch.full_like(std, math.exp(0.5)))
