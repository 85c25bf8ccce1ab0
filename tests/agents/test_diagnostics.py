"""Diagnostics of ℓ: Spearman, the floor share, accuracies and the toy report on fakes."""

from __future__ import annotations

import json
import math
from collections.abc import Callable

import numpy as np
import pytest
import torch
from torch import Tensor

from domain_pipe.agents.diagnostics import (
    discriminator_accuracies,
    floor_share,
    spearman,
    toy_discriminator_report,
    toy_pair_table,
    toy_true_mean_next_state,
)
from domain_pipe.agents.discriminator import DynamicsDiscriminator
from domain_pipe.agents.penalties import KL_CLIP, kl_weights

SIGMA = 0.05


# ----------------------------------------------------------------------------- spearman
def test_spearman_of_monotone_and_reversed_orders() -> None:
    x = np.linspace(-2.0, 3.0, 50)
    assert spearman(x, np.exp(x)) == pytest.approx(1.0)  # any increasing map
    assert spearman(x, -(x**3)) == pytest.approx(-1.0)
    assert spearman(torch.tensor(x), torch.tensor(np.exp(x))) == pytest.approx(1.0)


def test_spearman_with_ties_uses_average_ranks() -> None:
    # ranks x = (1, 2.5, 2.5, 4), y = (1, 2, 3, 4) → 4.5 / sqrt(4.5 · 5) = 3 / sqrt(10)
    assert spearman([1, 2, 2, 3], [1, 2, 3, 4]) == pytest.approx(3 / math.sqrt(10), abs=1e-12)
    # identical tie structure on both sides is still a perfect order
    assert spearman([0, 0, 1, 1, 2], [5, 5, 7, 7, 9]) == pytest.approx(1.0)
    # against pandas' (numpy-only) Spearman on heavily tied integers
    pandas = pytest.importorskip("pandas")
    rng = np.random.default_rng(0)
    x = rng.integers(0, 5, 200)
    y = x + rng.integers(0, 4, 200)
    expected = pandas.DataFrame({"x": x, "y": y}).corr(method="spearman").iloc[0, 1]
    assert spearman(x, y) == pytest.approx(expected, abs=1e-12)


def test_spearman_is_nan_when_undefined_and_rejects_bad_input() -> None:
    assert math.isnan(spearman([1.0, 1.0, 1.0], [1.0, 2.0, 3.0]))  # constant x: no rank variance
    assert math.isnan(spearman([1.0], [2.0]))
    assert math.isnan(spearman([], []))
    with pytest.raises(ValueError, match="same size"):
        spearman([1, 2], [1, 2, 3])
    with pytest.raises(ValueError, match="finite"):
        spearman([1, float("nan")], [1, 2])


# ----------------------------------------------------------------------------- floor share
def test_floor_share_counts_the_clamped_weights() -> None:
    log_ratio = torch.tensor([[-0.2, 0.1, 0.0, 3.0], [-0.1, 0.3, 0.0, 1.0]])  # (m=2, B=4)
    g = kl_weights(log_ratio)  # float32: the floor is the denormal 1.4e-45
    assert 0 < float(g[0]) != 1e-45  # so a naive float64 comparison would miss it
    assert floor_share(g) == 0.5  # pairs 0 (mean −0.15) and 2 (mean 0) sit at the floor
    assert floor_share(torch.zeros(3)) == 1.0  # flushed denormals count too
    assert floor_share(torch.tensor([0.5, 1e-3]), floor=1e-3) == 0.5
    assert floor_share(g.double()) == 0.0  # compared in g's dtype: 1.4e-45 > 1e-45 in float64
    assert floor_share(torch.tensor([1.0, 2.0]).clamp_min(KL_CLIP[0])) == 0.0
    assert math.isnan(floor_share(torch.empty(0)))


# ----------------------------------------------------------------------------- accuracies
def test_accuracies_are_the_noise_free_training_metrics() -> None:
    g = torch.Generator().manual_seed(0)
    disc = DynamicsDiscriminator(1, 1, 16, noise_std=0.0, generator=g)

    def rows(shift: float) -> dict[str, Tensor]:
        obs, act = torch.randn(64, 1, generator=g), torch.randn(64, 1, generator=g)
        return {"observations": obs, "actions": act, "next_observations": act + shift}

    offline, model = rows(0.0), rows(0.5)
    for _ in range(20):
        disc.update(offline, model, g)
    _, metrics = disc.loss(offline, model, disc.draw_noise(offline, model, g))
    got = discriminator_accuracies(disc, offline, model)
    assert got["accuracy_sa"] == pytest.approx(float(metrics["disc_accuracy_sa"]))
    assert got["accuracy_sas"] == pytest.approx(float(metrics["disc_accuracy"]))


# ----------------------------------------------------------------------------- toy report
class FakeToyModelEnv:
    """A 1-D toy "ensemble": elite e predicts Δs = true mean(a) + bias(a) ± 0.01 − s (the two
    elites' ±0.01 cancel); the non-elite member 2 is far off and must be ignored."""

    elites = [0, 1]

    def __init__(self, bias: Callable[[Tensor], Tensor]) -> None:
        self.bias = bias

    def _mean_next(self, obs: Tensor, act: Tensor) -> Tensor:
        true = torch.as_tensor(toy_true_mean_next_state(act.numpy()), dtype=torch.float32)
        return true + self.bias(act)  # (N, 1)

    def model(self, obs: Tensor, act: Tensor) -> tuple[Tensor, Tensor]:
        centre = self._mean_next(obs, act) - obs  # (N, 1)
        delta = torch.stack([centre + 0.01, centre - 0.01, centre + 5.0])  # (E=3, N, 1)
        mean = torch.cat([delta, torch.zeros_like(delta)], dim=-1)  # (E, N, o + 1) [Δs, r]
        return mean, torch.full_like(mean, 2 * math.log(SIGMA))

    def sample_next_states(
        self, obs: Tensor, act: Tensor, num_samples: int, generator: torch.Generator
    ) -> Tensor:
        mean = self._mean_next(obs, act)
        return mean + SIGMA * torch.randn((num_samples, *mean.shape), generator=generator)


class FakeDiscriminator:
    def __init__(self, fn: Callable[[Tensor, Tensor, Tensor], Tensor]) -> None:
        self.fn = fn

    def log_ratio(self, obs: Tensor, act: Tensor, next_obs: Tensor) -> Tensor:
        return self.fn(obs, act, next_obs)

    def logits(self, obs: Tensor, act: Tensor, next_obs: Tensor) -> tuple[Tensor, Tensor]:
        ell = self.fn(obs, act, next_obs)  # z_sa = 0 (ties → class 0), z_sas = ±ℓ/2
        return torch.zeros(*ell.shape, 2), torch.stack([-ell / 2, ell / 2], dim=-1)


class FakeAgent:
    def __init__(self, fn: Callable[[Tensor, Tensor, Tensor], Tensor]) -> None:
        self.discriminator = FakeDiscriminator(fn)


def _grid_pairs(size: int = 201) -> tuple[Tensor, Tensor]:
    """States from U(−1, 1) paired with actions on a grid over [−1, 1] (exactly symmetric, with
    an exact 0 for odd sizes): (N, 1) each."""
    half = (size - 1) // 2
    actions = (torch.arange(-half, size - half, dtype=torch.float32) / half)[:, None]
    states = torch.rand(size, 1, generator=torch.Generator().manual_seed(0)) * 2 - 1
    return states, actions


def test_pair_table_measures_the_elites_mean_error() -> None:
    states, actions = _grid_pairs()
    env = FakeToyModelEnv(lambda a: 0.5 * a**2)
    agent = FakeAgent(lambda s, a, s2: 2 * a[..., 0].abs())
    table = toy_pair_table(agent, env, states, actions, torch.Generator().manual_seed(1), 4)
    assert all(v.shape == (201,) for v in table.values())
    np.testing.assert_allclose(table["model_error"], 0.5 * actions[:, 0].numpy() ** 2, atol=1e-6)
    np.testing.assert_allclose(table["log_ratio_mean"], 2 * actions[:, 0].abs().numpy(), atol=1e-6)
    # the true mean is clip(μ(a), −1, 1): μ(1) = 1.2 is outside the state space
    assert toy_true_mean_next_state(np.array([1.0, 0.0]))[0] == 1.0


def test_report_when_the_log_ratio_tracks_the_error() -> None:
    """ℓ = 2|a| and error 0.5·a²: the same order everywhere → Spearman 1 (overall, in and out of
    support); only a = 0 (ℓ = 0) sits at the kl floor, and k3 too (its terms are 0 at ℓ = 0)."""
    states, actions = _grid_pairs()
    env = FakeToyModelEnv(lambda a: 0.5 * a**2)
    agent = FakeAgent(lambda s, a, s2: 2 * a[..., 0].abs())
    report = toy_discriminator_report(
        agent, env, states, actions, torch.Generator().manual_seed(1), 8
    )
    inside = actions[:, 0].abs() < 0.35
    assert report["pairs"] == 201 and report["in_support_pairs"] == int(inside.sum())
    assert report["out_of_support_pairs"] == 201 - int(inside.sum())
    for key in ("spearman", "spearman_in_support", "spearman_out_of_support"):
        # ≈, not ==: ±a tie in ℓ but their float32 errors differ in the last bit
        assert report[key] == pytest.approx(1.0, abs=1e-3), key
    at_zero = float((actions == 0).float().mean())
    assert at_zero == pytest.approx(1 / 201)
    assert report["floor_share_kl"] == pytest.approx(at_zero)
    assert report["floor_share_k3"] == pytest.approx(at_zero)
    assert report["log_ratio_min"] == pytest.approx(0.0, abs=1e-6)
    assert report["log_ratio_max"] == pytest.approx(2.0)
    assert report["log_ratio_mean"] == pytest.approx(float(2 * actions.abs().mean()), rel=1e-5)
    assert report["model_error_max"] == pytest.approx(0.5, abs=1e-6)
    json.dumps(report)  # JSON-ready


def test_report_with_a_noisy_log_ratio_from_the_next_states() -> None:
    """ℓ from the sampled s' (scaled distance to the true mean): noisy per sample, but its mean
    over 32 samples ranks a model error that grows out of the support."""
    states, actions = _grid_pairs()
    env = FakeToyModelEnv(lambda a: 0.4 * (a.abs() > 0.35) * a.abs())
    truth = lambda a: torch.as_tensor(  # noqa: E731
        toy_true_mean_next_state(a.numpy()), dtype=torch.float32
    )
    agent = FakeAgent(lambda s, a, s2: 3.0 * (s2 - truth(a)).abs()[..., 0] - 0.1)
    report = toy_discriminator_report(
        agent, env, states, actions, torch.Generator().manual_seed(2), 32
    )
    assert report["spearman_out_of_support"] > 0.9
    assert report["spearman"] > 0.7
    assert report["log_ratio_sample_min"] <= report["log_ratio_min"]
    assert report["log_ratio_sample_max"] >= report["log_ratio_max"]


def test_report_for_a_constant_log_ratio_is_nan_and_all_at_the_kl_floor() -> None:
    """Constant ℓ carries no ranking: Spearman is nan (documented), every pair is at the kl floor
    (mean ℓ < 0) while k3 = e^0.3 − 1 − 0.3 ≈ 0.05 keeps every pair off it."""
    states, actions = _grid_pairs(51)
    env = FakeToyModelEnv(lambda a: a.abs())
    agent = FakeAgent(lambda s, a, s2: torch.full(a.shape[:-1], -0.3))
    report = toy_discriminator_report(
        agent, env, states, actions, torch.Generator().manual_seed(3), 4
    )
    for key in ("spearman", "spearman_in_support", "spearman_out_of_support"):
        assert math.isnan(report[key]), key
    assert report["floor_share_kl"] == 1.0 and report["floor_share_k3"] == 0.0
    assert report["log_ratio_mean"] == pytest.approx(-0.3)


def test_report_adds_held_out_accuracies() -> None:
    """D_sa of the fake ties (→ class 0): 0.5 on balanced classes; D_sas calls a row "model"
    when ℓ > 0: ℓ = |s' − μ(a)| − 0.5σ is > 0 for most model rows (error 0.3) and < 0 for
    the offline ones at their true mean."""
    states, actions = _grid_pairs(101)
    env = FakeToyModelEnv(lambda a: torch.full_like(a, 0.3))
    truth = lambda a: torch.as_tensor(  # noqa: E731
        toy_true_mean_next_state(a.numpy()), dtype=torch.float32
    )
    agent = FakeAgent(lambda s, a, s2: (s2 - truth(a)).abs()[..., 0] - 0.5 * SIGMA)
    held_out = {"observations": states, "actions": actions, "next_observations": truth(actions)}
    report = toy_discriminator_report(
        agent, env, states, actions, torch.Generator().manual_seed(4), 4, held_out=held_out
    )
    assert report["accuracy_sa"] == 0.5
    assert report["accuracy_sas"] == 1.0


def test_report_runs_on_the_real_model_env_and_discriminator() -> None:
    """The interfaces the toy analysis uses: ``ModelEnv`` over a ``GaussianEnsemble`` (its
    ``model`` is the module: every member's mean) and a normalised ``DynamicsDiscriminator``."""
    from domain_pipe.agents.discriminator import discriminator_input_stats
    from domain_pipe.data.toy import ToyDataConfig, generate_toy_dataset
    from domain_pipe.dynamics.ensemble import GaussianEnsemble
    from domain_pipe.dynamics.ensemble_config import EnsembleConfig
    from domain_pipe.dynamics.model_env import ModelEnv

    g = torch.Generator().manual_seed(0)
    config = EnsembleConfig(
        num_members=3, num_elites=2, hidden=(8, 8), weight_decay=(0.0, 0.0, 0.0)
    )
    model_env = ModelEnv(GaussianEnsemble(1, 1, config, g), elites=[0, 2], env_name="toy")
    data = generate_toy_dataset(ToyDataConfig(transitions=200), np.random.default_rng(0))
    stats = discriminator_input_stats(data.observations, data.actions, data.next_observations)
    agent = FakeAgent(lambda s, a, s2: s2[..., 0])
    agent.discriminator = DynamicsDiscriminator(
        1, 1, 8, generator=g, input_mean=stats[0], input_std=stats[1]
    )
    states, actions = _grid_pairs(41)
    report = toy_discriminator_report(agent, model_env, states, actions, g, 5, held_out=None)
    assert report["pairs"] == 41 and all(
        math.isfinite(v) for k, v in report.items() if not k.startswith("spearman")
    )
    with torch.no_grad():
        mean, _ = model_env.model(states, actions, members=model_env.elites)  # (2, N, 2)
    expected = (states + mean[..., :1].mean(dim=0))[:, 0].numpy() - toy_true_mean_next_state(
        actions[:, 0].numpy()
    )
    table = toy_pair_table(agent, model_env, states, actions, g, 5)
    np.testing.assert_allclose(table["model_error"], np.abs(expected), rtol=1e-5, atol=1e-6)
