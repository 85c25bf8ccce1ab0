"""The SAC engine: updates, hooks, determinism and exact save/load."""

from __future__ import annotations

import io
from dataclasses import replace

import numpy as np
import torch
from torch import Tensor

from domain_pipe.agents.replay import ReplayBuffer
from domain_pipe.agents.sac import SAC
from domain_pipe.agents.sac_config import SACConfig

OBS_DIM, ACT_DIM = 5, 2
SMALL = SACConfig(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=32, backup_entropy=True)


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _batch(seed: int = 1, size: int = 32) -> dict[str, Tensor]:
    g = _gen(seed)
    return {
        "observations": torch.randn(size, OBS_DIM, generator=g),
        "actions": torch.rand(size, ACT_DIM, generator=g) * 2 - 1,
        "rewards": torch.randn(size, generator=g),
        "next_observations": torch.randn(size, OBS_DIM, generator=g),
        "terminals": (torch.rand(size, generator=g) < 0.1).float(),
    }


def _trained(seed: int, updates: int, config: SACConfig = SMALL) -> tuple[SAC, torch.Generator]:
    g = _gen(seed)
    agent = SAC(OBS_DIM, ACT_DIM, config, g)
    for i in range(updates):
        agent.update(_batch(i), g)
    return agent, g


def test_update_changes_every_network_and_returns_finite_detached_metrics(flat_state) -> None:
    agent = SAC(OBS_DIM, ACT_DIM, SMALL, _gen())
    before = {
        k: v.clone() for k, v in flat_state(agent.state_dict()).items() if isinstance(v, Tensor)
    }
    metrics = agent.update(_batch(), _gen(1))
    after = flat_state(agent.state_dict())
    for name in (
        "actor.head.weight",
        "critic.net.layers.0.weight",
        "target_critic.net.layers.0.weight",
        "log_alpha",
    ):
        assert not torch.equal(before[name], after[name]), name
    for name in (
        "critic_loss",
        "td_loss",
        "actor_loss",
        "alpha_loss",
        "alpha",
        "q_mean",
        "entropy",
    ):
        value = metrics[name]
        assert isinstance(value, Tensor) and value.dim() == 0 and not value.requires_grad, name
        assert torch.isfinite(value), name


def test_same_seed_gives_identical_weights(assert_states_equal) -> None:
    a, _ = _trained(3, 20)
    b, _ = _trained(3, 20)
    c, _ = _trained(4, 20)
    assert_states_equal(a.state_dict(), b.state_dict())
    assert not torch.equal(a.actor.head.weight, c.actor.head.weight)


def test_save_load_gives_identical_actions_and_continued_training(assert_states_equal) -> None:
    agent, g = _trained(0, 15)
    buffer = io.BytesIO()
    torch.save({"agent": agent.state_dict(), "rng": g.get_state()}, buffer)
    buffer.seek(0)
    saved = torch.load(buffer, weights_only=True)
    clone = SAC(OBS_DIM, ACT_DIM, SMALL, _gen(99))
    clone.load_state_dict(saved["agent"])
    g_clone = torch.Generator()
    g_clone.set_state(saved["rng"])
    obs = np.random.default_rng(0).normal(size=(8, OBS_DIM)).astype(np.float32)
    assert np.array_equal(agent.act(obs, deterministic=True), clone.act(obs, deterministic=True))
    assert np.array_equal(agent.act(obs, generator=g), clone.act(obs, generator=g_clone))
    for i in range(5):  # optimiser moments and log α were restored too
        agent.update(_batch(100 + i), g)
        clone.update(_batch(100 + i), g_clone)
    assert_states_equal(agent.state_dict(), clone.state_dict())


def test_td_target_terminal_and_entropy_backup() -> None:
    batch = _batch()
    batch["terminals"] = torch.ones(32)
    agent = SAC(OBS_DIM, ACT_DIM, SMALL, _gen())
    noise = agent.draw_noise(batch, _gen(1))
    assert torch.equal(agent.td_target(batch, noise), batch["rewards"])
    batch["terminals"] = torch.zeros(32)
    soft = agent.td_target(batch, noise)
    agent.config = replace(SMALL, backup_entropy=False)
    hard = agent.td_target(batch, noise)
    _, log_prob = agent.actor(batch["next_observations"], _gen(1))
    torch.testing.assert_close(soft, hard - 0.99 * agent.alpha * log_prob)


def test_paper_defaults() -> None:
    config = SACConfig()
    assert (config.lr_actor, config.lr_critic, config.lr_alpha) == (1e-4, 3e-4, 1e-4)
    assert (config.gamma, config.tau, config.batch_size, config.backup_entropy) == (
        0.99,
        5e-3,
        256,
        True,
    )
    assert SAC(OBS_DIM, ACT_DIM, SMALL, _gen()).target_entropy == -ACT_DIM


class _PenalisedSAC(SAC):
    def extra_critic_penalty(self, batch, q_pred, noise):
        penalty = 10.0 * q_pred.mean()
        return penalty, {"penalty": penalty.detach()}


def test_penalty_hook_and_td_weights() -> None:
    batch = _batch()
    plain = SAC(OBS_DIM, ACT_DIM, SMALL, _gen())
    penalised = _PenalisedSAC(OBS_DIM, ACT_DIM, SMALL, _gen())
    noise = plain.draw_noise(batch, _gen(1))
    loss_plain, _ = plain.critic_loss(batch, noise)
    loss_pen, metrics = penalised.critic_loss(batch, noise)
    torch.testing.assert_close(loss_pen - loss_plain, metrics["penalty"])
    batch["td_weights"] = torch.zeros(32)
    loss_zero, metrics = plain.critic_loss(batch, noise)
    assert loss_zero == 0 and metrics["td_loss"] == 0


def test_fixed_alpha() -> None:
    config = replace(SMALL, auto_alpha=False, init_alpha=0.2)
    agent, _ = _trained(0, 3, config)
    torch.testing.assert_close(agent.alpha, torch.tensor(0.2))


def test_update_from_replay_sample() -> None:
    rng = np.random.default_rng(0)
    replay = ReplayBuffer(100, OBS_DIM, ACT_DIM)
    replay.add_batch(
        observations=rng.normal(size=(50, OBS_DIM)),
        actions=rng.uniform(-1, 1, (50, ACT_DIM)),
        rewards=rng.normal(size=50),
        next_observations=rng.normal(size=(50, OBS_DIM)),
        terminals=rng.random(50) < 0.1,
        timeouts=np.zeros(50, bool),
    )
    agent, g = SAC(OBS_DIM, ACT_DIM, SMALL, _gen()), _gen(1)
    metrics = agent.update(replay.sample(32, g), g)
    assert torch.isfinite(metrics["critic_loss"])
