"""ModelEnv: shapes and alive masks, one random elite per row, determinism, save/load round trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import Tensor, nn

from domain_pipe.agents.networks import TanhGaussianActor
from domain_pipe.core.errors import UserError
from domain_pipe.data.toy import ToyDataConfig, generate_toy_dataset
from domain_pipe.dynamics.ensemble import GaussianEnsemble
from domain_pipe.dynamics.ensemble_config import EnsembleConfig
from domain_pipe.dynamics.model_env import ModelEnv, uniform_random_policy
from domain_pipe.dynamics.train import fit_ensemble, load_model, save_model


class ConstantModel(nn.Module):
    """Deterministic fake ensemble: member e predicts Δ = deltas[e] (o + 1 values), zero
    variance."""

    def __init__(self, deltas: Tensor) -> None:
        super().__init__()
        self.register_buffer("deltas", deltas)  # (E, o + 1)
        self.obs_dim = deltas.shape[1] - 1

    def forward(
        self, obs: Tensor, act: Tensor, members: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        deltas = self.deltas if members is None else self.deltas[members]  # (K, o + 1)
        mean = deltas[:, None, :].expand(-1, obs.shape[-2], -1)  # (K, N, o + 1)
        return mean, torch.full_like(mean, -float("inf"))  # std = 0: samples are the mean


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_rollout_shapes_and_masks_stop_after_done():
    deltas = torch.zeros(3, 12)
    deltas[:, 0], deltas[:, -1] = -0.2, 1.0  # z falls by 0.2 a step; reward 1
    env = ModelEnv(ConstantModel(deltas), elites=[0, 2], env_name="hopper")
    start = torch.zeros(4, 11)
    start[:, 0] = torch.tensor([1.25, 0.95, 0.8, 3.0])  # hopper z; done at steps 2, 1, 0, never
    actor = TanhGaussianActor(11, 3, (8,), generator=_gen(0))
    policy_gen = _gen(1)
    out = env.rollout(lambda o: actor(o, policy_gen)[0], start, horizon=5, generator=_gen(2))
    assert out["observations"].shape == out["next_observations"].shape == (5, 4, 11)
    assert out["actions"].shape == (5, 4, 3)
    for key in ("rewards", "terminals", "alive"):
        assert out[key].shape == (5, 4)
    assert out["terminals"].dtype == out["alive"].dtype == torch.bool
    expected_alive = torch.tensor(
        [[1, 1, 1, 1], [1, 1, 0, 1], [1, 0, 0, 1], [0, 0, 0, 1], [0, 0, 0, 1]]
    ).bool()
    assert torch.equal(out["alive"], expected_alive)
    expected_done = torch.zeros(5, 4, dtype=torch.bool)
    expected_done[2, 0] = expected_done[1, 1] = expected_done[0, 2] = True
    assert torch.equal(out["terminals"], expected_done)
    assert torch.equal(out["observations"][0], start)
    alive_next = out["alive"][1:]  # where the row lives on, s'_t is the next s_{t+1}
    assert torch.equal(
        out["next_observations"][:-1][alive_next], out["observations"][1:][alive_next]
    )
    assert torch.isfinite(out["observations"]).all()
    assert (out["rewards"][out["alive"]] == 1.0).all()


def test_each_row_uses_one_random_elite():
    deltas = (
        torch.arange(1.0, 8.0)[:, None].expand(7, 4).clone()
    )  # member e predicts e + 1 everywhere
    elites = [1, 3, 4, 6]
    env = ModelEnv(ConstantModel(deltas), elites, env_name="toy")
    obs, act = torch.zeros(2000, 3), torch.zeros(2000, 1)
    next_obs, reward, done = env.step(obs, act, _gen(0))
    row_value = reward  # (N,) the constant of the row's member
    assert torch.equal(next_obs, row_value[:, None].expand(-1, 3))  # all dims from the same member
    counts = {int(v) - 1: int((row_value == v).sum()) for v in row_value.unique()}
    assert set(counts) == set(elites)
    assert all(400 < c < 600 for c in counts.values()), counts  # ~500 each (uniform over 4 elites)
    assert not done.any()

    samples = env.sample_next_states(obs[:300], act[:300], m=10, generator=_gen(1))  # (m, N, o)
    assert samples.shape == (10, 300, 3)
    assert torch.equal(samples, samples[..., :1].expand(-1, -1, 3))
    assert set((samples[..., 0] - 1).long().unique().tolist()) == set(elites)
    assert (
        samples[..., 0].std(dim=0) > 0
    ).float().mean() > 0.9  # rows draw a fresh elite per sample


def _small_model(seed: int = 0) -> GaussianEnsemble:
    config = EnsembleConfig(num_members=5, num_elites=3, hidden=(16, 16), weight_decay=(1e-5,) * 3)
    return GaussianEnsemble(11, 3, config, _gen(seed))


def test_rollout_is_deterministic_given_generators():
    env = ModelEnv(_small_model(), [0, 2, 4], env_name="hopper")
    start = torch.randn(64, 11, generator=_gen(3)) * 0.1
    start[:, 0] += 1.25

    def run(seed: int) -> dict[str, Tensor]:
        return env.rollout(uniform_random_policy(3, _gen(seed)), start, 4, _gen(seed + 100))

    first, again, other = run(0), run(0), run(1)
    assert all(torch.equal(first[k], again[k]) for k in first)
    assert not torch.equal(first["next_observations"], other["next_observations"])


def test_fit_save_load_round_trip(tmp_path):
    batch = generate_toy_dataset(ToyDataConfig(), np.random.default_rng(0))
    config = EnsembleConfig(hidden=(32, 32), weight_decay=(1e-5,) * 3, max_epochs=3)
    result = fit_ensemble(batch, config, _gen(0))
    path = tmp_path / "model.pt"
    save_model(path, result.model, result.elites, metadata={"holdout_mse": result.holdout_mse})
    loaded, elites = load_model(path)
    assert elites == result.elites and loaded.config == config
    assert torch.equal(loaded.input_mean, result.model.input_mean)
    assert torch.equal(loaded.input_std, result.model.input_std)
    obs, act = torch.tensor(batch.observations[:50]), torch.tensor(batch.actions[:50])
    for a, b in zip(loaded(obs, act), result.model(obs, act)):
        assert torch.equal(a, b)
    step_a = ModelEnv(loaded, elites, "toy").step(obs, act, _gen(7))
    step_b = ModelEnv(result.model, result.elites, "toy").step(obs, act, _gen(7))
    assert all(torch.equal(a, b) for a, b in zip(step_a, step_b))
    torch.save({"something": 1}, tmp_path / "other.pt")
    with pytest.raises(UserError, match="not a domain-pipe dynamics model"):
        load_model(tmp_path / "other.pt")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_rollout_on_cuda_with_cpu_generator():
    env = ModelEnv(_small_model().cuda(), [0, 1, 2], env_name="hopper")
    start = torch.zeros(32, 11, device="cuda")
    start[:, 0] = 1.25
    out = env.rollout(uniform_random_policy(3, _gen(0)), start, 3, _gen(1))
    assert all(v.device.type == "cuda" for v in out.values())


def test_grouped_step_equals_gather_from_all_elites():
    """step() evaluates each row's own elite only; it must match sampling from all elites'
    outputs."""
    env = ModelEnv(_small_model(seed=4), [4, 0, 2], env_name="hopper")
    obs = torch.randn(257, 11, generator=_gen(5))
    act = torch.rand(257, 3, generator=_gen(6)) * 2 - 1
    next_obs, reward, _ = env.step(obs, act, _gen(8))
    reference = env.sample_next_states(obs, act, 1, _gen(8))[
        0
    ]  # same draws: choice (N,), noise (N, o+1)
    torch.testing.assert_close(next_obs, reference, rtol=1e-5, atol=1e-5)
    mean, _ = env.model(obs, act)  # (E, N, o+1)
    assert reward.shape == (257,) and torch.isfinite(reward).all()
    assert not torch.allclose(next_obs, obs + mean[4, :, :-1])  # rows do not all use one member
