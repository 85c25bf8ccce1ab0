"""D_sa / D_sas: the log dynamics ratio, training, and ω on a synthetic pair of linear systems."""

from __future__ import annotations

import math

import pytest
import torch
from model_env_fakes import LinearModelEnv

from domain_pipe.agents.discriminator import DynamicsDiscriminator
from domain_pipe.agents.penalties import kl_weights, omega_entropy, omega_from_g

OBS, ACT = 2, 1
SIGMA, OFFSET = 0.2, 0.3  # KL(model‖true) = o·offset²/(2σ²) = 2.25 where s_0 > 0, 0 elsewhere
TRAIN_STEPS, HIDDEN, LR = (
    1000,
    64,
    1e-3,
)  # smaller / faster than the paper's 256 and 3e-4 (test budget)


def _batch(system: LinearModelEnv, size: int, g: torch.Generator) -> dict[str, torch.Tensor]:
    obs = torch.rand(size, OBS, generator=g) * 2 - 1
    act = torch.rand(size, ACT, generator=g) * 2 - 1
    return {"observations": obs, "actions": act, "next_observations": system.step(obs, act, g)[0]}


def _trained(offset: float, seed: int = 0) -> tuple[DynamicsDiscriminator, LinearModelEnv, dict]:
    """Discriminator trained on true-system (offline) vs model-system transitions."""
    true_system = LinearModelEnv(OBS, ACT, noise_std=SIGMA)
    model_system = LinearModelEnv(OBS, ACT, noise_std=SIGMA, offset=offset)
    g = torch.Generator().manual_seed(seed)
    disc = DynamicsDiscriminator(OBS, ACT, HIDDEN, LR, 0.1, g)
    for _ in range(TRAIN_STEPS):
        metrics = disc.update(_batch(true_system, 256, g), _batch(model_system, 256, g), g)
    return disc, model_system, metrics


def _omega_on_model_batch(
    disc: DynamicsDiscriminator,
    model_system: LinearModelEnv,
    seed: int = 1,
    size: int = 128,
    samples: int = 10,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """g and ω of a model batch (m next states from the model, as in the engine).
    Returns obs, g, ω."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(size, OBS, generator=g) * 2 - 1
    act = torch.rand(size, ACT, generator=g) * 2 - 1
    next_obs = model_system.sample_next_states(obs, act, samples, g)  # (m, B, o)
    log_ratio = disc.log_ratio(
        obs.expand(samples, -1, -1), act.expand(samples, -1, -1), next_obs
    )  # (m, B)
    g_values = kl_weights(log_ratio)
    return obs, g_values, omega_from_g(g_values)


@pytest.fixture(scope="module")
def perturbed() -> tuple[DynamicsDiscriminator, LinearModelEnv, dict]:
    return _trained(OFFSET)


def test_logits_ranges_and_log_ratio_identity() -> None:
    g = torch.Generator().manual_seed(0)
    disc = DynamicsDiscriminator(OBS, ACT, 16, generator=g)
    obs, act, next_obs = (10 * torch.randn(7, 4, d, generator=g) for d in (OBS, ACT, OBS))
    z_sa, z_sas = disc.logits(obs, act, next_obs)
    assert z_sa.shape == z_sas.shape == (7, 4, 2)
    assert z_sa.abs().max() <= 2 and z_sas.abs().max() <= 4
    full = (z_sas[..., 1] - z_sas[..., 0]) - (
        z_sa[..., 1] - z_sa[..., 0]
    )  # docs/design.md §5.2 step 3
    log_ratio = disc.log_ratio(obs, act, next_obs)
    assert log_ratio.shape == (7, 4) and not log_ratio.requires_grad
    assert torch.allclose(log_ratio, full, atol=1e-6)


def test_update_is_one_adam_step_and_deterministic() -> None:
    def run(seed: int) -> tuple[DynamicsDiscriminator, dict]:
        g = torch.Generator().manual_seed(seed)
        disc = DynamicsDiscriminator(OBS, ACT, 16, generator=g)
        batch = _batch(LinearModelEnv(OBS, ACT), 32, g)
        before = [p.clone() for p in disc.parameters()]
        metrics = disc.update(batch, batch, g)
        assert all(not torch.equal(b, p) for b, p in zip(before, disc.parameters()))
        assert int(disc.optimizer.state_dict()["state"][0]["step"]) == 1
        return disc, metrics

    (a, metrics), (b, _) = run(3), run(3)
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters()))
    for value in metrics.values():
        assert value.dim() == 0 and not value.requires_grad and torch.isfinite(value)


def test_input_noise_comes_from_the_generator() -> None:
    disc = DynamicsDiscriminator(OBS, ACT, 16, generator=torch.Generator().manual_seed(0))
    batch = _batch(LinearModelEnv(OBS, ACT), 32, torch.Generator().manual_seed(1))
    losses = [disc.loss(batch, batch, torch.Generator().manual_seed(s))[0] for s in (5, 5, 6)]
    assert losses[0] == losses[1] and losses[0] != losses[2]
    disc.noise_std = 0.0
    assert (
        disc.loss(batch, batch, torch.Generator().manual_seed(5))[0]
        == disc.loss(batch, batch, torch.Generator().manual_seed(6))[0]
    )


def test_kl_estimate_separates_the_perturbed_region(perturbed) -> None:
    disc, model_system, metrics = perturbed
    assert metrics["disc_accuracy"] > 0.6  # (s, a, s') separable where the offset acts
    assert (
        abs(metrics["disc_accuracy_sa"] - 0.5) < 0.1
    )  # same (s, a) distribution in both data sets
    obs, g, omega = _omega_on_model_batch(disc, model_system)
    differs = obs[:, 0] > 0
    assert g[~differs].mean() < 0.1  # ≈ KL 0 where the dynamics agree
    assert g[differs].mean() > 1.0  # true KL 2.25 (noise on the inputs blurs it)
    assert omega[differs].sum() > 0.9  # ω puts its mass on the perturbed region


def test_omega_when_the_dynamics_agree_everywhere() -> None:
    """Documented behaviour, not a virtue: with KL ≈ 0 everywhere, g is noise around 0, the clamp
    at 1e-45 zeroes the states with a negative estimate, and ω is far from uniform. Asserted: ω is
    still a distribution and g stays small; measured (printed): entropy and max relative to
    uniform."""
    disc, model_system, _ = _trained(0.0)
    _, g, omega = _omega_on_model_batch(disc, model_system)
    assert (
        torch.isfinite(omega).all()
        and (omega >= 0).all()
        and torch.allclose(omega.sum(), torch.tensor(1.0))
    )
    assert g.mean() < 0.1
    size = len(omega)
    print(
        f"\nω when dynamics agree: entropy {omega_entropy(omega):.2f} nats "
        f"(uniform {math.log(size):.2f}), "
        f"max·B {omega.max() * size:.1f}, g at the 1e-45 floor {(g < 1e-30).float().mean():.0%}, "
        f"mean g {g.mean():.4f}"
    )
