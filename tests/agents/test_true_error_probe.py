"""The true-error probe on hopper: with a model whose error is known per pair and an ideal
discriminator (ℓ reads that error), ℓ and g rank the true error perfectly and the pairs with the
largest g are the wrong ones; ties of g (the clip's floor) split evenly in the tails, whatever
the rows' order; the per-horizon Spearman and the quantiles on constructed values; the record
says which rollout and which discriminators it measured (issue 43)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from domain_pipe.agents.model_based import ModelBasedAgent
from domain_pipe.agents.model_based_config import ModelBasedConfig
from domain_pipe.agents.sac_config import SACConfig
from domain_pipe.agents.true_error_probe import (
    TrueErrorProbe,
    adam_steps,
    by_horizon,
    error_quantiles,
    tail_means,
)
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


class _ConstantDiscriminator(_IdealDiscriminator):
    def log_ratio(self, obs, act, next_obs):
        return torch.zeros(obs.shape[:-1])  # ℓ ≡ 0: every g at the clip's floor, all tied


def _agent(discriminator) -> ModelBasedAgent:
    config = ModelBasedConfig(sac=SACConfig(actor_hidden=(8,), critic_hidden=(8,)))
    agent = ModelBasedAgent(11, 3, config, torch.Generator().manual_seed(0))
    agent.discriminator = discriminator
    return agent


def _rows(obs: torch.Tensor, act: torch.Tensor, model: _BiasedModel) -> dict[str, torch.Tensor]:
    n = len(obs)
    nxt = model.next_states(obs, act, model.next_state_noise(n, 1, None))[0]
    return {"observations": obs, "actions": act, "next_observations": nxt}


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


def test_with_the_ideal_discriminator_g_ranks_perfectly_in_every_horizon_step() -> None:
    obs, act = _hopper_pairs(300)
    model = _BiasedModel()
    rows = {**_rows(obs, act, model), "horizon": torch.arange(300) % 5 + 1}  # h = 1..5
    probe = TrueErrorProbe("hopper", {"observations": obs, "actions": act}, max_pairs=1000)
    metrics = probe.measure(_agent(_IdealDiscriminator()), model, rows, step=1000)
    assert metrics["true_error_spearman_g"].item() == pytest.approx(1.0)  # g = clamp(ℓ): monotone
    by_h = metrics["true_error_spearman_by_h"].tolist()
    assert len(by_h) == 5 and by_h == pytest.approx([1.0] * 5)
    assert metrics["true_error_spearman_g_by_h"].tolist() == pytest.approx([1.0] * 5)
    kept = ~SimulatorDynamics("hopper").velocity_clipped(obs.numpy())
    assert metrics["probe_pairs_by_h"].tolist() == [int(kept[h::5].sum()) for h in range(5)]
    assert metrics["probe_pairs"].tolist() == int(kept.sum())
    q10, q50, q90 = (metrics[f"true_error_q{q}"].item() for q in (10, 50, 90))
    assert q10 < q50 < q90  # the error has a spread for ℓ to rank
    assert metrics["true_error_top_g"] > metrics["true_error_bottom_g"]
    assert metrics["probe_g_floor_share"].item() < 0.05


def test_tied_g_at_the_floor_gives_tails_that_do_not_depend_on_row_order() -> None:
    obs, act = _hopper_pairs(200)
    model = _BiasedModel()
    rows = _rows(obs, act, model)
    probe = TrueErrorProbe("hopper", {"observations": obs, "actions": act}, max_pairs=1000)
    agent = _agent(_ConstantDiscriminator())
    first = probe.measure(agent, model, rows, step=0)
    permutation = torch.randperm(200, generator=torch.Generator().manual_seed(3))
    again = probe.measure(agent, model, {k: v[permutation] for k, v in rows.items()}, step=0)
    assert first["probe_g_floor_share"].item() == 1.0  # every g tied at the floor
    for name in ("true_error_top_g", "true_error_bottom_g", "true_error_mean"):
        assert again[name].item() == first[name].item(), name
    # all tied: both tails are the mean over every order of the pairs, i.e. the mean error
    assert first["true_error_top_g"].item() == pytest.approx(first["true_error_mean"].item())
    assert first["true_error_bottom_g"].item() == pytest.approx(first["true_error_mean"].item())
    assert np.isnan(first["true_error_spearman"].item())  # a constant ℓ ranks nothing


def test_a_tie_straddling_the_cut_enters_with_the_share_that_fits() -> None:
    # 30 pairs tied at the floor (the earliest, as in horizon order), 70 above it, distinct
    floor = np.float32(1e-45)
    g = np.concatenate([np.full(30, floor), np.linspace(1.0, 2.0, 70)])
    error = np.concatenate([np.arange(30.0), 100.0 + np.arange(70.0)])
    tails = tail_means(g, error)
    # the bottom tenth is 10 of the 30 tied pairs: their mean over every order, 14.5 (a stable
    # sort took the first ten rows: 4.5); the top tenth the 10 largest g
    assert tails["true_error_bottom_g"] == pytest.approx(error[:30].mean())
    assert tails["true_error_top_g"] == pytest.approx(error[-10:].mean())
    rng = np.random.default_rng(0)
    for _ in range(5):
        order = rng.permutation(100)
        assert tail_means(g[order], error[order]) == tails  # to the bit
    # a group straddling the cut: 5 at g = 0, then 20 tied at g = 1 of which 10 fit the
    # round(0.1 · 150) = 15 slots: k/m = 10/20 of the group's error sum
    g = np.concatenate([np.zeros(5), np.ones(20), 2.0 + np.arange(125.0)])
    error = np.concatenate([np.full(5, 1.0), np.arange(20.0), np.zeros(125)])
    bottom = (5 * 1.0 + 10 / 20 * np.arange(20.0).sum()) / 15
    assert tail_means(g, error)["true_error_bottom_g"] == pytest.approx(bottom)
    assert tail_means(g, error)["true_error_top_g"] == 0.0
    assert np.isnan(tail_means(np.array([]), np.array([]))["true_error_top_g"])


def test_per_horizon_spearman_and_quantiles_on_known_values() -> None:
    error = np.arange(1.0, 11.0)  # 1..10
    horizon = np.array([1] * 5 + [2] * 5)
    log_ratio = np.concatenate([error[:5], -error[5:]])  # ranks h = 1 rightly, h = 2 backwards
    g = np.concatenate([np.full(5, 0.5), error[5:]])  # constant at h = 1, right at h = 2
    got = by_horizon(log_ratio, g, error, horizon, 3)
    assert got["true_error_spearman_by_h"][:2] == pytest.approx([1.0, -1.0])
    assert np.isnan(got["true_error_spearman_by_h"][2])  # no pair at h = 3
    assert np.isnan(got["true_error_spearman_g_by_h"][0]) and got["true_error_spearman_g_by_h"][
        1
    ] == pytest.approx(1.0)
    assert got["true_error_mean_by_h"][:2] == [3.0, 8.0] and np.isnan(
        got["true_error_mean_by_h"][2]
    )
    assert error_quantiles(error) == pytest.approx(
        {"true_error_q10": 1.9, "true_error_q50": 5.5, "true_error_q90": 9.1}
    )
    assert all(np.isnan(v) for v in error_quantiles(np.array([])).values())


def test_the_record_says_which_rollout_and_which_discriminators_it_measured() -> None:
    obs, act = _hopper_pairs(120)
    model = _BiasedModel()
    rows = _rows(obs, act, model)
    agent = _agent(None)
    agent.discriminator = ModelBasedAgent(
        11, 3, agent.config, torch.Generator().manual_seed(1)
    ).discriminator  # a real one
    probe = TrueErrorProbe("hopper", {"observations": obs, "actions": act})
    untrained = probe.measure(agent, model, rows, step=0)
    assert untrained["probe_disc_step"].tolist() == 0 and untrained["probe_rollout_step"] == 0
    true_next = torch.tensor(model.sim.next_states(obs.numpy(), act.numpy()), dtype=torch.float32)
    offline = {**rows, "next_observations": true_next}
    for _ in range(3):
        agent.discriminator.update(offline, rows, torch.Generator().manual_seed(2))
    # measured at another step than its updates (the two fields are read apart)
    trained = probe.measure(agent, model, rows, step=7)
    assert trained["probe_disc_step"].tolist() == 3 and trained["probe_rollout_step"].tolist() == 7
    assert isinstance(trained["probe_pairs"].tolist(), int)
    reloaded = ModelBasedAgent(11, 3, agent.config, torch.Generator().manual_seed(4)).discriminator
    assert adam_steps(reloaded) == 0
    reloaded.load_full_state_dict(agent.discriminator.full_state_dict())
    assert adam_steps(reloaded) == 3  # a resumed run's discriminators keep their count
    assert adam_steps(_IdealDiscriminator()) == 0  # no optimiser: none taken


class _StepProbe:
    """Stands in for the probe in a run: what the trainer hands it, as the record shows it."""

    seen: list[dict] = []

    def __init__(self, env_name, offline, max_pairs=1000) -> None:
        pass

    @staticmethod
    def applies(env_name, obs_dim) -> bool:
        return True

    def measure(self, agent, model_env, rows, step):
        _StepProbe.seen.append({"horizon": rows["horizon"].clone(), "rows": len(rows["actions"])})
        return {
            "probe_rollout_step": torch.tensor(step),
            "probe_disc_step": torch.tensor(adam_steps(agent.discriminator)),
        }


def test_a_run_logs_the_probe_of_the_rollout_before_each_evaluation(tmp_path, monkeypatch) -> None:
    from model_env_fakes import LinearModelEnv, linear_dataset

    from domain_pipe.agents import model_based_trainer

    monkeypatch.setattr(model_based_trainer, "TrueErrorProbe", _StepProbe)
    _StepProbe.seen = []
    sac = SACConfig(actor_hidden=(8,), critic_hidden=(8,), batch_size=16)
    config = ModelBasedConfig(
        disc_hidden=8, disc_batch_size=8, rollout_batch=10, rollout_length=3, sac=sac,
        total_steps=30, rollout_every=10, eval_every=10, checkpoint_every=30,
    )  # fmt: skip
    result = model_based_trainer.train_offline(
        config, linear_dataset(100, 3, 2), LinearModelEnv(3, 2), None, tmp_path, 0
    )
    log = result.eval_log
    assert [r["step"] for r in log] == [10, 20, 30]
    assert [r["probe_rollout_step"] for r in log] == [0, 10, 20]  # the rollout before
    assert [r["probe_disc_step"] for r in log] == [0, 10, 20]  # the first: untrained
    assert all(isinstance(r["probe_disc_step"], int) for r in log)
    assert all(isinstance(r["disc_loss_sa"], float) for r in log)  # beside disc_loss_sas
    assert all(isinstance(r["disc_loss_sas"], float) for r in log)
    for seen in _StepProbe.seen:  # each row's rollout step, in horizon order
        horizon = seen["horizon"]
        assert len(horizon) == seen["rows"] and set(horizon.tolist()) <= {1, 2, 3}
        assert (horizon[1:] >= horizon[:-1]).all() and horizon[0] == 1
