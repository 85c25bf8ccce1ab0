"""Observation attacks (RA, AD): the Jeffreys divergence, the box, ε = 0, AD beats RA."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from domain_pipe.agents.networks import TanhGaussianActor
from domain_pipe.probes.attacks import (
    ObservationAttack,
    adversarial_delta,
    jeffreys,
    random_delta,
)

OBS, ACT = 11, 3


@pytest.fixture
def actor() -> TanhGaussianActor:
    return TanhGaussianActor(OBS, ACT, (64, 64), generator=torch.Generator().manual_seed(0))


def test_jeffreys_is_the_symmetrised_kl_of_diagonal_gaussians():
    g = torch.Generator().manual_seed(1)
    mp, mq = torch.randn(5, 4, generator=g), torch.randn(5, 4, generator=g)
    sp, sq = torch.rand(5, 4, generator=g) + 0.1, torch.rand(5, 4, generator=g) + 0.1
    p, q = torch.distributions.Normal(mp, sp), torch.distributions.Normal(mq, sq)
    kl = torch.distributions.kl_divergence
    expected = (kl(p, q) + kl(q, p)).sum(-1)
    torch.testing.assert_close(jeffreys(mp, sp, mq, sq), expected)
    torch.testing.assert_close(jeffreys(mp, sp, mp, sp), torch.zeros(5))


def test_both_attacks_stay_in_the_box(actor):
    half = torch.linspace(0.01, 0.5, OBS)
    obs = torch.randn(64, OBS, generator=torch.Generator().manual_seed(2))
    for delta in (
        random_delta(half, obs.shape, torch.Generator().manual_seed(3)),
        adversarial_delta(actor, obs, half, torch.Generator().manual_seed(3)),
    ):
        assert delta.shape == obs.shape
        assert (delta.abs() <= half + 1e-7).all()


def test_at_epsilon_zero_the_policy_sees_the_clean_observation(actor):
    obs = np.random.default_rng(0).normal(size=OBS).astype(np.float32)
    for kind in ("ra", "ad"):
        attack = ObservationAttack(kind, 0.0, np.ones(OBS), actor, torch.Generator())
        np.testing.assert_array_equal(attack(obs), obs)


def test_ad_moves_the_action_distribution_more_than_ra_on_the_same_states(actor):
    states = torch.randn(256, OBS, generator=torch.Generator().manual_seed(4))
    half = torch.full((OBS,), 0.1)
    with torch.no_grad():
        clean = actor.distribution_params(states)

    def divergence(delta):
        with torch.no_grad():
            return jeffreys(*clean, *actor.distribution_params(states + delta))

    ra = divergence(random_delta(half, states.shape, torch.Generator().manual_seed(5)))
    ad = divergence(adversarial_delta(actor, states, half, torch.Generator().manual_seed(5)))
    assert (ad >= ra - 1e-6).all()  # AD keeps the best of its start (RA's δ) and its steps
    assert ad.mean() > 2 * ra.mean()


def test_ad_leaves_the_actor_without_gradients(actor):
    states = torch.randn(8, OBS, generator=torch.Generator().manual_seed(6))
    adversarial_delta(actor, states, torch.full((OBS,), 0.1), torch.Generator().manual_seed(0))
    assert all(p.grad is None for p in actor.parameters())
