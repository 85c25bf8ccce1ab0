"""The true-error probe on hopper: with a model whose error is known per pair and an ideal
discriminator (ℓ reads that error), ℓ ranks the true error perfectly and the pairs with the
largest g are the wrong ones."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from domain_pipe.agents.model_based import ModelBasedAgent
from domain_pipe.agents.model_based_config import ModelBasedConfig
from domain_pipe.agents.sac_config import SACConfig
from domain_pipe.agents.true_error_probe import TrueErrorProbe
from domain_pipe.envs.make import make_env
from domain_pipe.envs.true_dynamics import SimulatorDynamics


def _hopper_pairs(n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    env, rng = make_env("hopper", seed=seed), np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    states, actions = [], []
    while len(states) < n:
        action = rng.uniform(-1, 1, 3)
        states.append(obs)
        actions.append(action)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
    return torch.tensor(np.array(states), dtype=torch.float32), torch.tensor(
        np.array(actions), dtype=torch.float32
    )


def _bias(obs: torch.Tensor) -> torch.Tensor:
    """The model's error of a pair: 0.5·|obs[5]| (the x velocity) added to every dimension."""
    return 0.5 * obs[..., 5:6].abs()


class _BiasedModel:
    """s' = the simulator's s' + the pair's bias: the model is wrong by a known amount."""

    def __init__(self) -> None:
        self.sim = SimulatorDynamics("hopper")

    def next_state_noise(self, num_pairs, num_samples, generator):
        return {"normal": torch.randn(num_samples, num_pairs, 11, generator=generator)}

    def next_states(self, obs, act, noise):
        true = torch.tensor(self.sim.next_states(obs.numpy(), act.numpy()), dtype=obs.dtype)
        return (true + _bias(obs)).expand(noise["normal"].shape[0], -1, -1)  # (m, N, o)


class _IdealDiscriminator:
    def log_ratio(self, obs, act, next_obs):
        return _bias(obs)[..., 0]  # ℓ = the pair's error (what a perfect one would read)


def test_an_ideal_discriminator_ranks_the_true_error_and_g_finds_the_wrong_pairs() -> None:
    obs, act = _hopper_pairs(300)
    model = _BiasedModel()
    rows = {
        "observations": obs,
        "actions": act,
        "next_observations": model.next_states(obs, act, model.next_state_noise(300, 1, None))[0],
    }
    config = ModelBasedConfig(sac=SACConfig(actor_hidden=(8,), critic_hidden=(8,)))
    agent = ModelBasedAgent(11, 3, config, torch.Generator().manual_seed(0))
    agent.discriminator = _IdealDiscriminator()
    probe = TrueErrorProbe("hopper", {"observations": obs, "actions": act}, max_pairs=200)
    metrics = probe.measure(agent, model, rows, step=1000)
    clipped = SimulatorDynamics("hopper").velocity_clipped(obs.numpy())
    assert metrics["velocity_clip_share"].item() == pytest.approx(
        clipped[torch.linspace(0, 299, 200).long().numpy()].mean()
    )
    assert metrics["true_error_spearman"].item() == pytest.approx(1.0)
    assert metrics["true_error_top_g"] > 3 * metrics["true_error_bottom_g"]
    expected = (_bias(obs) * 11**0.5)[torch.linspace(0, 299, 200).long()][
        ~torch.tensor(clipped[torch.linspace(0, 299, 200).long().numpy()])
    ]
    assert metrics["true_error_mean"].item() == pytest.approx(expected.mean().item(), rel=1e-4)
    assert metrics["support_share"].item() > 0.5  # the pairs are the offline data themselves


def test_the_probe_applies_to_mujoco_runs_only() -> None:
    assert TrueErrorProbe.applies("hopper", 11) and TrueErrorProbe.applies("walker2d", 17)
    assert not TrueErrorProbe.applies("toy", 1) and not TrueErrorProbe.applies(None, 11)
    assert not TrueErrorProbe.applies("no-such-env", 11)
    assert not TrueErrorProbe.applies("hopper", 3)  # a hopper name on other data: no probe
