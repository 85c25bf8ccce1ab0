"""D_sa / D_sas: the log dynamics ratio, training, and ω on a synthetic pair of linear systems."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from model_env_fakes import LinearModelEnv

from domain_pipe.agents.discriminator import (
    STD_FLOOR,
    DynamicsDiscriminator,
    discriminator_input_stats,
)
from domain_pipe.agents.penalties import kl_weights, omega_entropy, omega_from_g
from domain_pipe.data.toy import ToyDataConfig, generate_toy_dataset
from domain_pipe.envs.toy import toy_mean, toy_std

OBS, ACT = 2, 1
SIGMA, OFFSET = 0.2, 0.3  # KL(model‖true) = o·offset²/(2σ²) = 2.25 where s_0 > 0, 0 elsewhere
TRAIN_STEPS, HIDDEN, LR = (
    1000,
    64,
    1e-3,
)  # smaller / faster than the paper's 256 and 3e-4 (test budget)


def _noise(disc: DynamicsDiscriminator, rows: dict, seed: int) -> dict:
    """The input noise of one loss on ``rows`` (as offline and as model rows), from ``seed``."""
    return disc.draw_noise(rows, rows, torch.Generator().manual_seed(seed))


def _loss(disc: DynamicsDiscriminator, offline: dict, model: dict, seed: int):
    """``disc.loss`` with its input noise drawn from ``seed``."""
    return disc.loss(
        offline, model, disc.draw_noise(offline, model, torch.Generator().manual_seed(seed))
    )


def _batch(system: LinearModelEnv, size: int, g: torch.Generator) -> dict[str, torch.Tensor]:
    obs = torch.rand(size, OBS, generator=g) * 2 - 1
    act = torch.rand(size, ACT, generator=g) * 2 - 1
    return {"observations": obs, "actions": act, "next_observations": system.step(obs, act, g)[0]}


def _trained(
    offset: float, seed: int = 0, layers: int = 1
) -> tuple[DynamicsDiscriminator, LinearModelEnv, dict]:
    """Discriminator trained on true-system (offline) vs model-system transitions."""
    true_system = LinearModelEnv(OBS, ACT, noise_std=SIGMA)
    model_system = LinearModelEnv(OBS, ACT, noise_std=SIGMA, offset=offset)
    g = torch.Generator().manual_seed(seed)
    disc = DynamicsDiscriminator(OBS, ACT, HIDDEN, LR, 0.1, g, layers=layers)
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


def test_input_noise_comes_from_the_draws() -> None:
    disc = DynamicsDiscriminator(OBS, ACT, 16, generator=torch.Generator().manual_seed(0))
    batch = _batch(LinearModelEnv(OBS, ACT), 32, torch.Generator().manual_seed(1))
    losses = [_loss(disc, batch, batch, s)[0] for s in (5, 5, 6)]
    assert losses[0] == losses[1] and losses[0] != losses[2]
    disc.noise_std = 0.0
    assert _loss(disc, batch, batch, 5)[0] == _loss(disc, batch, batch, 6)[0]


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


# ----------------------------------------------------------------------------- input stats
REFERENCE = Path(__file__).parent / "reference" / "discriminator_reference.pt"


def _stats(obs_dim: int = OBS, act_dim: int = ACT) -> tuple[torch.Tensor, torch.Tensor]:
    size = 2 * obs_dim + act_dim
    return torch.linspace(-1.0, 2.0, size), torch.linspace(0.5, 3.0, size)


# the reference was written on another CPU: its floats are compared within these tolerances
# (docs/design.md §10), since vector units (AVX2, AVX-512, AMX) round the last bits differently
RTOL, ATOL = 1e-5, 1e-6


def _close(got: torch.Tensor, want: torch.Tensor, what: str) -> None:
    torch.testing.assert_close(got, want, rtol=RTOL, atol=ATOL, msg=what)


def test_without_stats_reproduces_the_pre_normalisation_outputs() -> None:
    """``reference/discriminator_reference.pt`` holds the outputs of the discriminator as it was
    before input normalisation existed (written by that code: obs 2, act 1, hidden 8, lr 1e-3,
    noise 0.1, init seed 11; loss with noise seed 5; three updates with seed 7, then 4 more draws
    from that generator). Without stats every value must match within float tolerance and the
    generator must have made as many draws (its next draws agree)."""
    ref = torch.load(REFERENCE, weights_only=True)
    probe, offline, model = (ref["inputs"][k] for k in ("probe", "offline", "model"))
    probe_args = (probe["observations"], probe["actions"], probe["next_observations"])
    disc = DynamicsDiscriminator(2, 1, 8, 1e-3, 0.1, torch.Generator().manual_seed(11))
    assert not disc.normalizes_inputs and disc.state_dict().keys() == ref["init"].keys()
    for k, v in disc.state_dict().items():
        _close(v, ref["init"][k], f"init {k}")
    z_sa, z_sas = disc.logits(*probe_args)
    _close(z_sa, ref["logits_sa"], "logits_sa")
    _close(z_sas, ref["logits_sas"], "logits_sas")
    _close(disc.log_ratio(*probe_args), ref["log_ratio"], "log_ratio")
    loss, metrics = _loss(disc, offline, model, 5)
    _close(loss.detach(), ref["loss"], "loss")
    for k in ref["loss_metrics"]:
        _close(metrics[k], ref["loss_metrics"][k], f"loss metric {k}")
    g = torch.Generator().manual_seed(7)
    for step, expected in enumerate(ref["update_metrics"]):
        got = disc.update(offline, model, g)
        for k in expected:
            _close(got[k], expected[k], f"update {step} {k}")
    _close(torch.randn(4, generator=g), ref["after_generator_draw"], "next generator draws")
    state = disc.full_state_dict()
    assert state["networks"].keys() == ref["trained_full_state"]["networks"].keys()
    for k, v in state["networks"].items():
        _close(v, ref["trained_full_state"]["networks"][k], f"trained {k}")
    _close(disc.log_ratio(*probe_args), ref["trained_log_ratio"], "trained log_ratio")


def test_input_stats_from_the_offline_arrays() -> None:
    rng = np.random.default_rng(0)
    obs = rng.normal(3.0, 2.0, (500, OBS)).astype(np.float32)
    act = rng.uniform(-1, 1, (500, ACT)).astype(np.float32)
    next_obs = rng.normal(-1.0, 0.1, (500, OBS)).astype(np.float32)
    mean, std = discriminator_input_stats(obs, act, next_obs)
    assert mean.shape == std.shape == (2 * OBS + ACT,)
    assert mean.dtype == std.dtype == torch.float32
    joint = np.concatenate([obs, act, next_obs], axis=1).astype(np.float64)  # (s, a, s') layout
    np.testing.assert_allclose(mean.numpy(), joint.mean(0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(std.numpy(), joint.std(0), rtol=1e-6)
    from_tensors = discriminator_input_stats(*(torch.as_tensor(x) for x in (obs, act, next_obs)))
    assert all(torch.equal(a, b) for a, b in zip(from_tensors, (mean, std)))
    # a 1-D toy dataset: (N, 1) columns or flat (N,) arrays give the same three-entry stats
    flat = discriminator_input_stats(obs[:, 0], act[:, 0], next_obs[:, 0])
    assert flat[0].shape == (3,)


def test_stats_are_validated_and_the_std_floored() -> None:
    g = torch.Generator().manual_seed(0)
    mean, std = _stats()
    with pytest.raises(ValueError, match="together"):
        DynamicsDiscriminator(OBS, ACT, 8, generator=g, input_mean=mean)
    with pytest.raises(ValueError, match=r"shape \(5,\)"):
        DynamicsDiscriminator(OBS, ACT, 8, generator=g, input_mean=mean[:4], input_std=std[:4])
    std = std.clone()
    std[1] = 0.0
    disc = DynamicsDiscriminator(OBS, ACT, 8, generator=g, input_mean=mean, input_std=std)
    assert disc.input_std[1] == STD_FLOOR and torch.equal(disc.input_mean, mean)
    assert disc.normalizes_inputs


def test_standardised_inputs_are_the_raw_networks_on_z_scores() -> None:
    """With stats, every output is the un-normalised discriminator (same weights) evaluated at
    (x − mean) / std — for D_sa on the (s, a) part of the stats, for D_sas on all of them."""
    mean, std = _stats()
    raw = DynamicsDiscriminator(OBS, ACT, 16, generator=torch.Generator().manual_seed(0))
    normed = DynamicsDiscriminator(
        OBS, ACT, 16, generator=torch.Generator().manual_seed(0), input_mean=mean, input_std=std
    )
    assert all(torch.equal(p, q) for p, q in zip(raw.parameters(), normed.parameters()))
    g = torch.Generator().manual_seed(1)
    obs, act, next_obs = (torch.randn(5, 3, d, generator=g) for d in (OBS, ACT, OBS))
    z = lambda x, lo, hi: (x - mean[lo:hi]) / std[lo:hi]  # noqa: E731
    z_args = (z(obs, 0, OBS), z(act, OBS, OBS + ACT), z(next_obs, OBS + ACT, None))
    for got, expected in zip(normed.logits(obs, act, next_obs), raw.logits(*z_args)):
        torch.testing.assert_close(got, expected, rtol=0, atol=1e-6)
    torch.testing.assert_close(
        normed.log_ratio(obs, act, next_obs), raw.log_ratio(*z_args), rtol=0, atol=1e-6
    )


def test_noise_is_relative_to_each_dimensions_std() -> None:
    """The noise of ``_noisy`` is noise_std·std per raw dimension, drawn in the same order from the
    same generator as without stats (so it is the raw noise times std)."""
    mean, std = _stats()
    kwargs = dict(noise_std=0.1, generator=torch.Generator().manual_seed(0))
    raw = DynamicsDiscriminator(OBS, ACT, 8, **kwargs)
    normed = DynamicsDiscriminator(OBS, ACT, 8, **kwargs, input_mean=mean, input_std=std)
    zeros = {
        "observations": torch.zeros(20000, OBS),
        "actions": torch.zeros(20000, ACT),
        "next_observations": torch.zeros(20000, OBS),
    }
    raw_noise = torch.cat(raw._noisy(zeros, _noise(raw, zeros, 3), "offline"), dim=-1)
    normed_noise = torch.cat(normed._noisy(zeros, _noise(normed, zeros, 3), "offline"), dim=-1)
    torch.testing.assert_close(normed_noise, raw_noise * std, rtol=1e-6, atol=0)
    torch.testing.assert_close(normed_noise.std(dim=0), 0.1 * std, rtol=0.03, atol=0)


def test_saved_stats_make_a_loaded_discriminator_evaluate_the_same_log_ratio(tmp_path) -> None:
    mean, std = _stats()
    g = torch.Generator().manual_seed(0)
    disc = DynamicsDiscriminator(OBS, ACT, 16, generator=g, input_mean=mean, input_std=std)
    system = LinearModelEnv(OBS, ACT)
    for _ in range(3):
        disc.update(_batch(system, 32, g), _batch(system, 32, g), g)
    path = tmp_path / "disc.pt"
    torch.save(disc.full_state_dict(), path)
    state = torch.load(path, weights_only=True)
    assert torch.equal(state["networks"]["input_mean"], mean)
    probe = _batch(system, 64, torch.Generator().manual_seed(9))
    args = (probe["observations"], probe["actions"], probe["next_observations"])
    # built without stats (as ModelBasedAgent.load does): it adopts the saved ones
    loaded = DynamicsDiscriminator(OBS, ACT, 16, generator=torch.Generator().manual_seed(5))
    loaded.load_full_state_dict(state)
    assert loaded.normalizes_inputs and torch.equal(loaded.input_std, disc.input_std)
    assert torch.equal(loaded.log_ratio(*args), disc.log_ratio(*args))
    assert torch.equal(
        _loss(loaded, probe, probe, 2)[0],
        _loss(disc, probe, probe, 2)[0],
    )
    # a checkpoint without stats (every one from before normalisation) loads as raw
    raw = DynamicsDiscriminator(OBS, ACT, 16, generator=torch.Generator().manual_seed(6))
    loaded.load_full_state_dict(raw.full_state_dict())
    assert not loaded.normalizes_inputs
    assert torch.equal(loaded.log_ratio(*args), raw.log_ratio(*args))


def test_a_loaded_model_based_agent_keeps_the_discriminator_stats(tmp_path) -> None:
    """Through ``ModelBasedAgent.save`` / ``.load`` (which builds the agent without data)."""
    from domain_pipe.agents.model_based import ModelBasedAgent
    from domain_pipe.agents.model_based_config import ModelBasedConfig
    from domain_pipe.agents.sac_config import SACConfig

    sac = SACConfig(actor_hidden=(8,), critic_hidden=(8,), batch_size=16)
    config = ModelBasedConfig(disc_hidden=8, disc_normalize=True, sac=sac)
    agent = ModelBasedAgent(OBS, ACT, config, torch.Generator().manual_seed(0))
    agent.discriminator.set_input_stats(*_stats())  # what the construction site will do
    agent.save(tmp_path / "agent.pt")
    loaded = ModelBasedAgent.load(tmp_path / "agent.pt")
    probe = _batch(LinearModelEnv(OBS, ACT), 32, torch.Generator().manual_seed(1))
    args = (probe["observations"], probe["actions"], probe["next_observations"])
    assert loaded.discriminator.normalizes_inputs
    assert torch.equal(loaded.discriminator.log_ratio(*args), agent.discriminator.log_ratio(*args))


def test_normalised_training_on_a_toy_like_problem() -> None:
    """Toy MDP offline data (s' ~ N(μ(a), σ(a)), a ~ N(0, 0.35)) vs a "model" whose next state is
    shifted by +0.3 where |a| > 0.5: normalised training runs with finite losses, and ℓ is larger
    on the shifted pairs (printed)."""
    rng = np.random.default_rng(0)
    data = generate_toy_dataset(ToyDataConfig(transitions=2000), rng)
    mean, std = discriminator_input_stats(data.observations, data.actions, data.next_observations)
    assert mean.shape == (3,)
    obs, act = torch.as_tensor(data.observations), torch.as_tensor(data.actions)
    offline_next = torch.as_tensor(data.next_observations)

    def model_next(a: torch.Tensor, g: torch.Generator) -> torch.Tensor:
        mu = torch.as_tensor(toy_mean(a.numpy()), dtype=torch.float32).clamp(-1, 1)
        sigma = torch.as_tensor(toy_std(a.numpy()), dtype=torch.float32)
        return mu + 0.3 * (a.abs() > 0.5) + sigma * torch.randn(a.shape, generator=g)

    g = torch.Generator().manual_seed(0)
    disc = DynamicsDiscriminator(1, 1, 32, 1e-3, 0.1, g, input_mean=mean, input_std=std)
    for _ in range(300):
        rows = torch.randint(len(obs), (128,), generator=g)
        offline = {
            "observations": obs[rows],
            "actions": act[rows],
            "next_observations": offline_next[rows],
        }
        model = dict(offline, next_observations=model_next(act[rows], g))
        metrics = disc.update(offline, model, g)
        assert all(torch.isfinite(v) for v in metrics.values())
    a = torch.linspace(-1, 1, 201)[:, None]
    s = torch.zeros_like(a)
    ell = disc.log_ratio(
        s.expand(8, -1, -1), a.expand(8, -1, -1), model_next(a.expand(8, -1, -1), g)
    )
    ell = ell.mean(dim=0)  # (201,)
    shifted = a[:, 0].abs() > 0.5
    assert torch.isfinite(ell).all()
    print(
        f"\nnormalised toy: mean ℓ shifted {ell[shifted].mean():.3f}, "
        f"unshifted {ell[~shifted].mean():.3f}, accuracy sas {metrics['disc_accuracy']:.3f}, "
        f"sa {metrics['disc_accuracy_sa']:.3f}"
    )
    assert ell[shifted].mean() > ell[~shifted].mean()


def _linear_shapes(net: torch.nn.Sequential) -> list[tuple[int, int]]:
    return [(m.in_features, m.out_features) for m in net if isinstance(m, torch.nn.Linear)]


def test_two_hidden_layers_are_two_linear_relu_blocks_and_keep_the_identity() -> None:
    """``layers=2``: each classifier is (in→h) ReLU (h→h) ReLU (h→2), the log ratio still equals
    the logits' difference (Eq. 12), and the default (one layer) keeps its former shapes."""
    g = torch.Generator().manual_seed(3)
    deep = DynamicsDiscriminator(OBS, ACT, 16, generator=g, layers=2)
    assert _linear_shapes(deep.sa_net) == [(OBS + ACT, 16), (16, 16), (16, 2)]
    assert _linear_shapes(deep.sas_net) == [(2 * OBS + ACT, 16), (16, 16), (16, 2)]
    one = DynamicsDiscriminator(OBS, ACT, 16, generator=torch.Generator().manual_seed(3))
    assert _linear_shapes(one.sa_net) == [(OBS + ACT, 16), (16, 2)]
    probe = _batch(LinearModelEnv(OBS, ACT), 64, torch.Generator().manual_seed(4))
    args = (probe["observations"], probe["actions"], probe["next_observations"])
    z_sa, z_sas = deep.logits(*args)
    want = (z_sas[..., 1] - z_sas[..., 0]) - (z_sa[..., 1] - z_sa[..., 0])
    torch.testing.assert_close(deep.log_ratio(*args), want)
    assert not torch.equal(deep.log_ratio(*args), one.log_ratio(*args))


def test_a_two_layer_discriminator_learns_the_perturbed_region() -> None:
    """The deeper classifier trains as the default one does: on the pair of linear systems its
    KL estimate is about 0 where the dynamics agree and large where the model is offset."""
    disc, model_system, metrics = _trained(OFFSET, layers=2)
    assert metrics["disc_accuracy"] > 0.6
    obs, g, omega = _omega_on_model_batch(disc, model_system)
    differs = obs[:, 0] > 0
    assert g[~differs].mean() < 0.1 and g[differs].mean() > 1.0
    assert omega[differs].sum() > 0.9


def test_disc_layers_reaches_the_agent_survives_a_save_and_must_be_positive(tmp_path) -> None:
    from domain_pipe.agents.model_based import ModelBasedAgent
    from domain_pipe.agents.model_based_config import ModelBasedConfig
    from domain_pipe.agents.sac_config import SACConfig
    from domain_pipe.store.stage import ParamError

    sac = SACConfig(actor_hidden=(8,), critic_hidden=(8,), batch_size=16)
    agent = ModelBasedAgent(
        OBS, ACT, ModelBasedConfig(disc_hidden=8, disc_layers=2, sac=sac), torch.Generator()
    )
    assert _linear_shapes(agent.discriminator.sas_net) == [(2 * OBS + ACT, 8), (8, 8), (8, 2)]
    agent.save(tmp_path / "agent.pt")
    loaded = ModelBasedAgent.load(tmp_path / "agent.pt")
    assert _linear_shapes(loaded.discriminator.sas_net) == [(2 * OBS + ACT, 8), (8, 8), (8, 2)]
    with pytest.raises(ParamError, match="disc_layers"):
        ModelBasedConfig(disc_layers=0)
