"""The oracle reading (``omega="oracle"``, issue 43): each stored model pair carries the
simulator's true error ‖ŝ' − s'‖₂, the probe's own definition; ω = g / Σg on the penalty's
states puts its weight where the model is wrong; only the state reading, no discriminators;
refused where no true dynamics exist; the column survives wrap-around and checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from model_env_fakes import LinearModelEnv

from domain_pipe.agents.model_based import ModelBasedAgent
from domain_pipe.agents.model_based_config import (
    METHOD_NAMES,
    ORACLE_ENVS,
    ModelBasedConfig,
    method_of,
    oracle_env,
    refuse_without_oracle,
)
from domain_pipe.agents.model_based_trainer import collect_rollouts, offline_buffer_from
from domain_pipe.agents.oracle import OracleBuffer, TrueNextState
from domain_pipe.agents.penalty_readings import TRUE_ERROR, OracleAtState, make_reading
from domain_pipe.agents.replay import ReplayBuffer
from domain_pipe.agents.sac_config import SACConfig
from domain_pipe.agents.true_error_probe import TrueErrorProbe
from domain_pipe.core.errors import UserError
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.envs.make import make_env
from domain_pipe.envs.toy import toy_mean
from domain_pipe.envs.true_dynamics import VELOCITY_CLIP, SimulatorDynamics
from domain_pipe.store.stage import ParamError

SMALL = SACConfig(actor_hidden=(8,), critic_hidden=(8,))


def _hopper_dataset(n: int, seed: int = 0) -> TransitionBatch:
    """``n`` hopper transitions of a uniform random policy (the true env's)."""
    env, rng = make_env("hopper", seed=seed), np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows: dict[str, list] = {k: [] for k in ("observations", "actions", "next_observations")}
    ends = []
    while len(ends) < n:
        action = rng.uniform(-1, 1, 3)
        nxt, _, terminated, truncated, _ = env.step(action)
        rows["observations"].append(obs)
        rows["actions"].append(action)
        rows["next_observations"].append(nxt)
        ends.append((terminated, truncated))
        obs = env.reset()[0] if terminated or truncated else nxt
    terminals, timeouts = (np.array(col, dtype=bool) for col in zip(*ends))
    timeouts[-1] = not terminals[-1]
    stops = np.flatnonzero(terminals[:-1] | timeouts[:-1]) + 1
    return TransitionBatch(
        **{k: np.array(v, dtype=np.float32) for k, v in rows.items()},
        rewards=np.zeros(n, dtype=np.float32),
        terminals=terminals,
        timeouts=timeouts,
        episode_starts=np.concatenate([[0], stops]).astype(np.int64),
    )


class _AnyDiscriminator:  # the probe measures only with one; its ℓ does not enter the error
    def log_ratio(self, obs, act, next_obs):
        return torch.zeros(obs.shape[:-1])


def test_the_stored_true_error_is_the_probes_on_the_same_pairs() -> None:
    dataset = _hopper_dataset(300)
    offline = offline_buffer_from(dataset, "cpu")
    config = ModelBasedConfig(omega="oracle", rollout_batch=40, rollout_length=3, sac=SMALL)
    agent = ModelBasedAgent(11, 3, config, torch.Generator().manual_seed(0))
    assert agent.discriminator is None  # the oracle trains none
    model_env = LinearModelEnv(obs_dim=11, act_dim=3, terminal_bound=1e9)
    buffer = OracleBuffer(config.model_buffer_capacity, 11, 3)
    metrics = collect_rollouts(
        agent, model_env, offline, buffer, torch.Generator().manual_seed(1),
        oracle=TrueNextState("hopper"),
    )  # fmt: skip
    n = len(buffer)
    assert n == 40 * 3  # nothing terminates
    rows = {name: buffer.data[name][:n] for name in buffer.data}
    stored = rows[TRUE_ERROR]
    # the simulator's own step from each stored (s, a), then the norm (true_dynamics.py)
    sim = SimulatorDynamics("hopper")
    true_next = sim.next_states(rows["observations"].numpy(), rows["actions"].numpy())
    expected = np.linalg.norm(rows["next_observations"].numpy() - true_next, axis=-1)
    np.testing.assert_allclose(stored.numpy(), expected, rtol=1e-5)
    assert metrics["oracle_error_mean"].item() == pytest.approx(expected.mean(), rel=1e-5)
    # the probe's true_error_mean on the same rows (all of them; it leaves out clipped ones)
    probe = TrueErrorProbe("hopper", offline.data, max_pairs=n)
    measuring = ModelBasedAgent(11, 3, ModelBasedConfig(sac=SMALL), torch.Generator())
    measuring.discriminator = _AnyDiscriminator()  # its g is the probe's business, not ours
    probed = probe.measure(measuring, model_env, rows, step=0)
    kept = ~sim.velocity_clipped(rows["observations"].numpy())
    assert probed["true_error_mean"].item() == pytest.approx(stored[kept].mean().item(), rel=1e-5)


def test_omega_at_the_state_reading_weighs_the_pairs_by_their_true_error() -> None:
    config = ModelBasedConfig(omega="oracle", sac=SACConfig(batch_size=64, **_hidden()))
    agent = ModelBasedAgent(2, 1, config, torch.Generator().manual_seed(0))
    assert isinstance(agent.reading, OracleAtState) and config.omega_at_mode == "state"
    offline, model = ReplayBuffer(50, 2, 1), OracleBuffer(50, 2, 1)
    g = torch.Generator().manual_seed(0)
    for buffer in (offline, model):
        rows = {
            "observations": torch.randn(50, 2, generator=g),
            "actions": torch.rand(50, 1, generator=g),
            "rewards": torch.zeros(50),
            "next_observations": torch.randn(50, 2, generator=g),
            "terminals": torch.zeros(50, dtype=torch.bool),
            "timeouts": torch.zeros(50, dtype=torch.bool),
        }
        if buffer is model:  # the model is wrong by 10× where s_0 > 0
            rows[TRUE_ERROR] = torch.where(rows["observations"][:, 0] > 0, 1.0, 0.1)
        buffer.add_batch(**rows)
    batch = agent.sample_batch(offline, model, torch.Generator().manual_seed(2))
    assert torch.all(batch[TRUE_ERROR][: config.num_offline] == 0)  # offline rows: s' is true
    weights, metrics = agent.batch_weights(batch, None, {})
    omega = weights["omega"]  # (Bp,) over the model rows
    error = batch[TRUE_ERROR][config.num_offline :]
    torch.testing.assert_close(omega, error / error.sum())  # Eq. 11
    wrong = batch["observations"][config.num_offline :, 0] > 0
    assert 0 < wrong.sum() < len(wrong)
    assert omega[wrong].min() == pytest.approx(10 * omega[~wrong].max())
    assert metrics["model_error_mean"].item() == pytest.approx(error.mean().item())


def _hidden() -> dict:
    return {"actor_hidden": (8,), "critic_hidden": (8,)}


def test_the_oracle_weighs_at_the_state_only_and_needs_no_discriminator() -> None:
    for at in ("action", "batch", "factored"):
        with pytest.raises(ParamError, match="must be state for omega oracle"):
            ModelBasedConfig(omega="oracle", omega_at=at)
    config = ModelBasedConfig(omega="oracle", omega_at="state")
    assert config.uses_oracle and not config.uses_discriminator
    assert isinstance(make_reading(config), OracleAtState)
    with pytest.raises(ParamError, match="must be uniform for COMBO"):
        ModelBasedConfig(algo="combo", omega="oracle")
    with pytest.raises(ParamError, match="td_weight: must be none for omega oracle"):
        ModelBasedConfig(omega="oracle", td_weight="ratio")
    # its runs are their own method in tables, never DOMAIN's rows
    assert method_of({"algo": "domain", "omega": "oracle"}) == "domain-oracle"
    assert METHOD_NAMES["domain-oracle"] == "DOMAIN, ω oracle"


def test_the_oracle_envs_are_the_simulators_and_the_toy() -> None:
    assert set(ORACLE_ENVS) == {*VELOCITY_CLIP, "toy"}
    assert oracle_env("hopper") == "hopper" and oracle_env("toy") == "toy"
    for name in (None, "", "no-such-env", "Ant-v5"):
        assert oracle_env(name) is None
        with pytest.raises(UserError, match="--omega oracle needs the env's true dynamics"):
            refuse_without_oracle(name)
    with pytest.raises(UserError):
        TrueNextState(None)


def test_the_toys_true_next_state_is_its_noise_free_step() -> None:
    act = torch.tensor([[-1.0], [-0.4], [0.0], [0.5], [1.0]])
    obs = torch.zeros(5, 1)
    model_next = torch.full((5, 1), 0.3)
    error = TrueNextState("toy").true_error(obs, act, model_next)
    expected = np.abs(0.3 - np.clip(toy_mean(act.numpy()[:, 0]), -1, 1))
    np.testing.assert_allclose(error.numpy(), expected, rtol=1e-6)


def test_the_oracle_column_wraps_with_its_rows_and_is_checkpointed() -> None:
    buffer = OracleBuffer(5, 1, 1)

    def rows(values):
        n = len(values)
        column = torch.tensor(values, dtype=torch.float32)
        return {
            "observations": column[:, None],
            "actions": torch.zeros(n, 1),
            "rewards": torch.zeros(n),
            "next_observations": torch.zeros(n, 1),
            "terminals": torch.zeros(n, dtype=torch.bool),
            "timeouts": torch.zeros(n, dtype=torch.bool),
            TRUE_ERROR: 10 * column,
        }

    buffer.add_batch(**rows([1, 2, 3]))
    buffer.add_batch(**rows([4, 5, 6, 7]))  # wraps: rows 6, 7 overwrite 1, 2
    buffer.add_batch(**rows(list(range(8, 16))))  # more than the capacity: the newest 5
    torch.testing.assert_close(buffer.data[TRUE_ERROR], 10 * buffer.data["observations"][:, 0])
    restored = OracleBuffer(5, 1, 1)
    restored.load_state_dict(buffer.state_dict())
    for name in buffer.data:
        torch.testing.assert_close(restored.data[name], buffer.data[name])
    sample = restored.sample(20, torch.Generator().manual_seed(0))
    torch.testing.assert_close(sample[TRUE_ERROR], 10 * sample["observations"][:, 0])
    with pytest.raises(KeyError, match=TRUE_ERROR):
        buffer.add_batch(**{k: v for k, v in rows([1]).items() if k != TRUE_ERROR})
    plain = ReplayBuffer(5, 1, 1)
    plain.add_batch(**{k: v for k, v in rows([1]).items() if k != TRUE_ERROR})
    with pytest.raises(ValueError, match="no 'true_error' column"):
        OracleBuffer(5, 1, 1).load_state_dict(plain.state_dict())
