"""The DOMAIN / COMBO / MOPO engine: config, one update's shapes, baselines, save/load,
exact resume (one short end-to-end run and its crash/resume; the loop's schedule, a shorter then
longer run and refused resumes are tested with a fake update in test_training_loops.py)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from model_env_fakes import LinearGymEnv, LinearModelEnv, linear_dataset

from domain_pipe.agents.model_based import ModelBasedAgent
from domain_pipe.agents.model_based_config import ModelBasedConfig, published_config
from domain_pipe.agents.model_based_trainer import (
    CHECKPOINT_NAME,
    ModelBasedResult,
    collect_rollouts,
    final_metric,
    final_scores,
    offline_buffer_from,
    train_offline,
)
from domain_pipe.agents.penalties import uniform_omega, weighted_cql_penalty
from domain_pipe.agents.replay import ReplayBuffer
from domain_pipe.agents.sac_config import SACConfig
from domain_pipe.agents.seed_stack import add_seed_dim
from domain_pipe.data.scores import normalized_score
from domain_pipe.store.stage import make_params, params_dict

OBS, ACT, BATCH = 3, 2, 32
SMALL_SAC = SACConfig(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=BATCH)
SMALL = ModelBasedConfig(
    disc_hidden=16, disc_batch_size=24, rollout_batch=40, rollout_length=3, sac=SMALL_SAC
)
TINY_RUN = replace(
    SMALL,
    total_steps=300,
    rollout_every=100,
    eval_every=100,
    eval_episodes=2,
    checkpoint_every=100,
    score_last_evals=2,
    td_weight="ratio",
)
SEED = 11
VARIANTS = {
    "domain-kl": SMALL,
    "domain-ratio-h2o": replace(SMALL, omega="ratio", td_weight="ratio"),
    "combo": replace(SMALL, algo="combo"),
    "mopo": replace(SMALL, algo="mopo"),
    "domain-kl3": replace(SMALL, omega="kl3"),
    "domain-at-state": replace(SMALL, omega_at="state"),
    "domain-at-action": replace(SMALL, omega_at="action"),
    "domain-at-batch-kl3": replace(SMALL, omega="kl3", omega_at="batch"),
    "combo-mix": replace(SMALL, algo="combo", penalty_states="mix"),
    # COMBO as published: every row's state, 10 + 10 + 10 π(·|s′) actions, deterministic backup
    "combo-published": replace(
        SMALL,
        algo="combo",
        penalty_states="mix",
        num_next_actions=10,
        sac=replace(SMALL_SAC, backup_entropy=False),
    ),
    "domain-at-batch-next": replace(SMALL, omega_at="batch", num_next_actions=5),
    "domain-at-action-mix": replace(SMALL, omega_at="action", penalty_states="mix"),
    "domain-at-factored": replace(SMALL, omega_at="factored"),
    # the uniform-ω controls of the pair readings (ĝ ≡ 1, no discriminator)
    "uniform-at-batch": replace(SMALL, omega="uniform", omega_at="batch"),
    "uniform-at-factored": replace(SMALL, omega="uniform", omega_at="factored"),
}


class _Interrupt(Exception):
    """Simulated crash raised from the progress callback."""


def _setup(config: ModelBasedConfig, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    model_env = LinearModelEnv(OBS, ACT, offset=0.3)
    agent = ModelBasedAgent(OBS, ACT, config, g)
    offline = offline_buffer_from(linear_dataset(500, OBS, ACT), "cpu")
    model_buffer = ReplayBuffer(config.model_buffer_capacity, OBS, ACT)
    collect_rollouts(agent, model_env, offline, model_buffer, g)
    return agent, model_env, offline, model_buffer, g


def _run(
    tmp: Path, config: ModelBasedConfig = TINY_RUN, progress=None, seed: int = SEED
) -> ModelBasedResult:
    return train_offline(
        config,
        linear_dataset(400, OBS, ACT),
        LinearModelEnv(OBS, ACT, offset=0.3),
        lambda: LinearGymEnv(OBS, ACT),
        tmp,
        seed,
        progress=progress,
        env_name="hopper",
    )


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> ModelBasedResult:
    return _run(tmp_path_factory.mktemp("reference"))


def test_config_resolution_and_validation() -> None:
    assert ModelBasedConfig().omega_mode == "kl" and ModelBasedConfig().uses_discriminator
    combo = ModelBasedConfig(algo="combo")
    assert (
        combo.omega_mode == "uniform" and not combo.uses_discriminator and combo.uses_critic_penalty
    )
    mopo = ModelBasedConfig(algo="mopo")
    assert mopo.omega_mode is None and not mopo.uses_critic_penalty and not mopo.uses_discriminator
    defaults = ModelBasedConfig()
    assert defaults.num_offline == 128 and defaults.model_buffer_capacity == 50_000 * 5 * 5
    assert (defaults.sac.lr_actor, defaults.sac.lr_critic, defaults.sac.lr_alpha) == (
        1e-4,
        3e-4,
        1e-4,
    )
    assert defaults.sac.backup_entropy  # the paper's Eq. 6
    # ω over the batch's pairs (Eq. 9) where the discriminators give it; COMBO and MOPO per state
    assert defaults.omega_at_mode == "batch"
    assert ModelBasedConfig(omega="ratio").omega_at_mode == "batch"
    assert ModelBasedConfig(algo="combo").omega_at_mode == "state"
    assert ModelBasedConfig(algo="mopo").omega_at_mode == "state"
    assert ModelBasedConfig(omega_at="state").omega_at_mode == "state"
    for bad in (
        dict(algo="cql"),
        dict(algo="combo", omega="kl"),
        dict(algo="mopo", td_weight="ratio"),
        dict(omega="softmax"),
        dict(real_ratio=1.0),
        dict(algo="mopo", omega_at="batch"),  # MOPO has no ω to place
        dict(omega_at="pair"),
        dict(penalty_states="real"),
    ):
        with pytest.raises(ValueError):
            ModelBasedConfig(**bad)
    assert (
        make_params(ModelBasedConfig, json.loads(json.dumps(params_dict(TINY_RUN))), "c")
        == TINY_RUN
    )


def test_published_configs_are_the_baselines_as_their_authors_ran_them() -> None:
    """``published_config``: DOMAIN's defaults for domain; COMBO's and MOPO's published settings
    under any field given (a nested sac mapping merges, it does not replace)."""
    assert published_config("domain") == ModelBasedConfig()
    combo = published_config("combo", sac={"batch_size": 128})
    assert (combo.penalty_states, combo.num_next_actions, combo.num_penalty_actions) == (
        "mix",
        10,
        30,
    )
    assert not combo.sac.backup_entropy and combo.sac.batch_size == 128
    assert combo.sac.actor_hidden == combo.sac.critic_hidden == (256, 256, 256)
    mopo = published_config("mopo")
    assert (mopo.real_ratio, mopo.mopo_members, mopo.sac.lr_actor) == (0.05, "all", 3e-4)
    assert mopo.sac.target_entropy == -3.0 and mopo.num_offline == 12  # int(0.05 · 256), as MOPO
    assert published_config("combo", cql_lambda=0.5).cql_lambda == 0.5


@pytest.mark.parametrize("name", list(VARIANTS))
def test_shapes_of_one_update(name: str) -> None:
    config = VARIANTS[name]
    agent, model_env, offline, model_buffer, g = _setup(config)
    n_off, n_model = config.num_offline, BATCH - config.num_offline
    assert config.rollout_batch <= len(model_buffer) <= config.rollout_batch * config.rollout_length
    batch = agent.sample_batch(offline, model_buffer, g)
    for field, shape in {
        "observations": (BATCH, OBS),
        "actions": (BATCH, ACT),
        "rewards": (BATCH,),
        "next_observations": (BATCH, OBS),
        "terminals": (BATCH,),
    }.items():
        assert batch[field].shape == shape, field
    weight_noise = agent.draw_step(offline, model_buffer, model_env, g)["weight_noise"]
    weights, _ = agent.batch_weights(batch, model_env, weight_noise)
    pairwise = {"penalty_actions", "penalty_log_prob", "penalty_log_g"}
    penalty = (
        ({"omega"} if config.omega_at_mode == "state" else pairwise)
        if config.uses_critic_penalty
        else set()
    )
    assert set(weights) == penalty | ({"td_weights"} if config.td_weight == "ratio" else set())
    n_penalty = BATCH if config.penalty_states == "mix" else n_model  # states of the LSE
    if "omega" in weights:
        assert weights["omega"].shape == (n_penalty,) and torch.allclose(
            weights["omega"].sum(), torch.tensor(1.0)
        )
    k, k_policy = config.num_penalty_actions, 10 + config.num_next_actions
    if "penalty_log_g" in weights:
        assert weights["penalty_actions"].shape == (n_penalty, k, ACT)
        assert weights["penalty_log_prob"].shape == (n_penalty, k_policy)
        assert weights["penalty_log_g"].shape == (n_penalty, k)
        assert torch.allclose(weights["penalty_log_g"].exp().mean(), torch.tensor(1.0))
    if "td_weights" in weights:
        assert weights["td_weights"].shape == (BATCH,) and torch.all(
            weights["td_weights"][:n_off] == 1
        )
    noise = agent.penalty_action_noise(n_model, g, torch.device("cpu"))
    q_rand, q_pi, log_prob = agent.cql_action_values(
        batch["observations"][n_off:], batch["next_observations"][n_off:], noise
    )
    assert (
        q_rand.shape == (2, n_model, 10)
        and q_pi.shape == (2, n_model, k_policy)
        and log_prob.shape == (n_model, k_policy)
    )
    assert agent.td_target(batch, agent.draw_noise(batch, g)).shape == (BATCH,)
    assert agent.critic(batch["observations"], batch["actions"]).shape == (2, BATCH)
    if agent.discriminator is not None:
        z_sa, z_sas = agent.discriminator.logits(
            batch["observations"], batch["actions"], batch["next_observations"]
        )
        assert z_sa.shape == z_sas.shape == (BATCH, 2)
        samples = model_env.sample_next_states(
            batch["observations"][n_off:], batch["actions"][n_off:], 10, g
        )
        assert samples.shape == (10, n_model, OBS)
    metrics = agent.train_step(offline, model_buffer, model_env, g)
    for key, value in metrics.items():
        assert value.dim() == 0 and not value.requires_grad and torch.isfinite(value), key
    assert ("penalty" in metrics) == config.uses_critic_penalty
    assert ("disc_accuracy" in metrics) == config.uses_discriminator
    # where the penalty went: of the n_penalty states, and g's floor where there is a g
    assert ("penalty_states_effective" in metrics) == config.uses_critic_penalty
    if config.uses_critic_penalty:
        assert 1.0 - 1e-4 <= metrics["penalty_states_effective"].item() <= n_penalty + 1e-3
    has_g = config.uses_critic_penalty and config.omega_mode != "uniform"
    assert ("g_floor_share" in metrics) == has_g
    if has_g:
        assert 0.0 <= metrics["g_floor_share"].item() <= 1.0


def test_update_never_syncs_with_the_host(monkeypatch: pytest.MonkeyPatch) -> None:
    agent, model_env, offline, model_buffer, g = _setup(VARIANTS["domain-ratio-h2o"])

    def forbidden(*args, **kwargs):
        raise AssertionError("host sync inside the update")

    for method in ("item", "tolist", "__bool__", "__float__", "__int__"):
        monkeypatch.setattr(torch.Tensor, method, forbidden)
    agent.train_step(offline, model_buffer, model_env, g)


def test_penalty_hook_at_state_is_the_weighted_cql_penalty() -> None:
    agent, model_env, offline, model_buffer, g = _setup(VARIANTS["domain-at-state"])
    draws = agent.draw_step(offline, model_buffer, model_env, g)
    batch, noise = draws["batch"], draws["noise"]
    batch.update(agent.batch_weights(batch, model_env, draws["weight_noise"])[0])
    q_pred = agent.critic(batch["observations"], batch["actions"])
    assert {"penalty_uniform", "penalty_policy_noise"} <= set(noise)  # drawn before the update
    penalty, metrics = agent.extra_critic_penalty(batch, q_pred, noise)
    model_rows = agent.penalty_rows(batch)
    q_rand, q_pi, log_prob = agent.cql_action_values(
        model_rows["observations"], model_rows["next_observations"], noise
    )
    expected = weighted_cql_penalty(
        q_rand, q_pi, log_prob, ACT, batch["omega"], q_pred[:, : agent.num_offline]
    )
    assert torch.equal(penalty, SMALL.cql_lambda * expected) and torch.equal(
        metrics["penalty"], expected.detach()
    )


def test_published_combo_penalty_is_cql_over_30_actions_on_every_row() -> None:
    """COMBO as published (OfflineRL-Kit's combo.py, CQL's cql.py): on all B rows' states,
    LSE over 10 uniform actions (− log 0.5^A), 10 from π(·|s) and 10 from π(·|s′), each at
    Q(s, ·) minus its own log π, averaged over states, minus the offline rows' mean Q."""
    agent, model_env, offline, model_buffer, g = _setup(VARIANTS["combo-published"])
    draws = agent.draw_step(offline, model_buffer, model_env, g)
    batch, noise = draws["batch"], draws["noise"]
    batch.update(agent.batch_weights(batch, model_env, draws["weight_noise"])[0])
    q_pred = agent.critic(batch["observations"], batch["actions"])  # (C, B)
    penalty, _ = agent.extra_critic_penalty(batch, q_pred, noise)
    obs, next_obs = batch["observations"], batch["next_observations"]  # every row: ρ = mix
    assert noise["penalty_uniform"].shape[0] == BATCH

    def policy_values(states, policy_noise):  # Q(s, a ~ π(·|states)) − log π(a|states)
        with torch.no_grad():
            actions, log_prob = agent.actor(
                states.unsqueeze(1).expand(-1, 10, -1), noise=policy_noise
            )
        return agent.critic(obs.unsqueeze(1), actions) - log_prob  # (C, B, 10)

    uniform = noise["penalty_uniform"] * 2 - 1
    values = torch.cat(
        [
            agent.critic(obs.unsqueeze(1), uniform) - ACT * math.log(0.5),
            policy_values(obs, noise["penalty_policy_noise"]),
            policy_values(next_obs, noise["penalty_next_noise"]),
        ],
        dim=-1,
    )  # (C, B, 30)
    lse = torch.logsumexp(values, dim=-1) - math.log(30)  # (C, B)
    offline_q = q_pred[:, : agent.num_offline].mean(dim=-1)  # (C,)
    expected = SMALL.cql_lambda * (lse.mean(dim=-1) - offline_q).sum()
    assert torch.allclose(penalty, expected, atol=1e-5)
    assert not agent.sac_config.backup_entropy


def test_combo_is_domain_with_uniform_omega(assert_states_equal) -> None:
    runs = []
    for config in (replace(SMALL, algo="combo"), replace(SMALL, algo="domain", omega="uniform")):
        agent, model_env, offline, model_buffer, g = _setup(config)
        assert agent.discriminator is None
        assert torch.equal(
            agent.reading.omega(
                agent, {"observations": offline.data["observations"][:8]}, model_env, g
            )[0],
            uniform_omega(8),
        )
        for _ in range(3):
            agent.train_step(offline, model_buffer, model_env, g)
        runs.append(agent.state_dict())
    runs[0].pop("method_config"), runs[1].pop("method_config")
    assert_states_equal(runs[0], runs[1])


@pytest.mark.parametrize("members", ["all", "elites"])
def test_mopo_stores_penalised_rewards(members: str) -> None:
    """r − c·max ‖σ‖ over every member (MOPO's code) or over the elites only."""
    config = replace(VARIANTS["mopo"], mopo_members=members)
    agent, model_env, _, model_buffer, _ = _setup(config)
    data = model_buffer.data
    rows = slice(0, len(model_buffer))
    raw = model_env.reward(data["observations"][rows], data["actions"][rows])
    # member e has log-variance log σ² + 0.1·e on all o+1 outputs; the last is no elite
    worst = model_env.num_members - 1 if members == "all" else max(model_env.elites)
    assert worst == (2 if members == "all" else 1)
    uncertainty = math.sqrt(OBS + 1) * model_env.noise_std * math.exp(0.05 * worst)
    assert torch.allclose(data["rewards"][rows], raw - config.mopo_penalty * uncertainty, atol=1e-5)
    assert agent.discriminator is None


def test_save_load_predict(
    reference: ModelBasedResult, tmp_path: Path, assert_states_equal
) -> None:
    loaded = ModelBasedAgent.load(reference.agent_path)
    assert loaded.config == TINY_RUN
    assert_states_equal(loaded.state_dict(), reference.agent.state_dict())
    obs = torch.randn(16, OBS, generator=torch.Generator().manual_seed(5))
    assert (
        loaded.act(obs, deterministic=True) == reference.agent.act(obs, deterministic=True)
    ).all()
    sampled = [
        agent.act(obs, generator=torch.Generator().manual_seed(9))
        for agent in (loaded, reference.agent)
    ]
    assert (sampled[0] == sampled[1]).all()
    loaded.save(tmp_path / "again.pt")
    assert_states_equal(
        torch.load(tmp_path / "again.pt", weights_only=True), reference.agent.state_dict()
    )


def _assert_same_run(
    result: ModelBasedResult, reference: ModelBasedResult, assert_states_equal
) -> None:
    assert result.steps == reference.steps == TINY_RUN.total_steps
    assert_states_equal(result.agent.state_dict(), reference.agent.state_dict())
    assert_states_equal(result.model_buffer.state_dict(), reference.model_buffer.state_dict())
    assert result.eval_log == reference.eval_log
    assert (result.workdir / "eval.jsonl").read_text() == (
        reference.workdir / "eval.jsonl"
    ).read_text()
    assert result.final_score == reference.final_score


def test_crash_then_resume_equals_uninterrupted(
    tmp_path: Path, reference: ModelBasedResult, assert_states_equal
) -> None:
    def crash(step: int, total: int, info: dict) -> None:
        if step == 250:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        _run(tmp_path, progress=crash)
    assert torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)["step"] == 200
    _assert_same_run(_run(tmp_path), reference, assert_states_equal)


def test_eval_log_and_final_score(reference: ModelBasedResult) -> None:
    lines = [
        json.loads(line) for line in (reference.workdir / "eval.jsonl").read_text().splitlines()
    ]
    assert lines == reference.eval_log and [r["step"] for r in lines] == [100, 200, 300]
    for record in lines:
        for key in (
            "return_mean",
            "normalized_score",
            "q_mean",
            "alpha",
            "penalty",
            "omega_mean",
            "omega_max",
            "omega_entropy",
            "model_error_mean",
            "disc_accuracy",
            "td_weight_mean",
        ):
            assert isinstance(record[key], float), key
        assert len(record["returns"]) == 2
        assert record["normalized_score"] == pytest.approx(
            normalized_score("hopper", record["return_mean"])
        )
    assert reference.final_score == pytest.approx(
        sum(r["normalized_score"] for r in lines[-2:]) / 2
    )
    summary = json.loads((reference.workdir / "result.json").read_text())
    assert summary["final_score"] == reference.final_score


def test_final_score_is_the_mean_of_the_last_evaluations_never_the_best() -> None:
    log = [
        {"normalized_score": s, "return_mean": 10 * s}
        for s in (10.0, 90.0, 20.0, 30.0, 40.0, 50.0, 60.0)
    ]
    assert final_scores(log, 5) == (40.0, 400.0)
    assert final_scores([{"normalized_score": None, "return_mean": 3.0}], 5) == (None, 3.0)


def test_a_final_metric_skips_evaluations_without_a_finite_value() -> None:
    log = [{"true_error_spearman": v} for v in (0.9, 0.2, float("nan"), 0.4)] + [{}]
    # the last 4: 0.2, NaN (a Spearman of constant inputs), 0.4 and a record without it
    assert final_metric(log, "true_error_spearman", 4) == pytest.approx(0.3)
    assert final_metric(log[2:3], "true_error_spearman", 4) is None


@pytest.mark.parametrize("algo", ["domain", "mopo"])
def test_runs_with_the_real_model_env(algo: str) -> None:
    from domain_pipe.dynamics.ensemble import GaussianEnsemble
    from domain_pipe.dynamics.ensemble_config import EnsembleConfig
    from domain_pipe.dynamics.model_env import ModelEnv

    obs_dim, act_dim = 17, 6  # halfcheetah: never terminates, so rollouts keep every row
    g = torch.Generator().manual_seed(0)
    ensemble = GaussianEnsemble(
        obs_dim,
        act_dim,
        EnsembleConfig(num_members=3, num_elites=2, hidden=(8, 8), weight_decay=(0.0, 0.0, 0.0)),
        g,
    )
    model_env = ModelEnv(ensemble, elites=[0, 2], env_name="halfcheetah")
    config = replace(SMALL, algo=algo, rollout_length=2)
    agent = ModelBasedAgent(obs_dim, act_dim, config, g)
    offline = offline_buffer_from(linear_dataset(200, obs_dim, act_dim), "cpu")
    model_buffer = ReplayBuffer(config.model_buffer_capacity, obs_dim, act_dim)
    metrics = collect_rollouts(agent, model_env, offline, model_buffer, g)
    assert len(model_buffer) == config.rollout_batch * 2
    assert ("reward_penalty" in metrics) == (algo == "mopo")
    metrics = agent.train_step(offline, model_buffer, model_env, g)
    assert all(torch.isfinite(value) for value in metrics.values())


@pytest.mark.parametrize("name", ["domain-kl", "domain-at-state", "combo", "mopo"])
def test_the_update_draws_nothing_once_its_noise_is_drawn(
    name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every draw of a step is made by ``draw_step``; the step itself (discriminator, weights,
    SAC's update) draws nothing."""
    agent, model_env, offline, model_buffer, g = _setup(VARIANTS[name])
    draws = add_seed_dim(agent.draw_step(offline, model_buffer, model_env, g))

    def forbidden(*args, **kwargs):
        raise AssertionError("a random draw inside the step")

    with monkeypatch.context() as patched:
        for draw in ("randn", "rand", "randint", "normal", "multinomial", "bernoulli"):
            patched.setattr(torch, draw, forbidden)
        agent.stack.apply_step(draws, model_env)


@pytest.mark.slow  # torch.compile (inductor) compiles the update: ~12 s on 2 cores
def test_compiled_update_equals_eager_within_float_tolerance() -> None:
    """torch.compile (inductor on CPU) of the update: 3 train steps from one state agree."""
    runs = []
    for compiled in (False, True):
        agent, model_env, offline, model_buffer, g = _setup(VARIANTS["domain-at-state"])
        if compiled:
            agent.compile_update()
        for _ in range(3):
            metrics = agent.train_step(offline, model_buffer, model_env, g)
        runs.append((agent.state_dict(), metrics))
    (eager, eager_metrics), (compiled, compiled_metrics) = runs
    for key in ("q_mean", "td_loss", "penalty", "actor_loss"):
        torch.testing.assert_close(compiled_metrics[key], eager_metrics[key], rtol=1e-4, atol=1e-5)
    for part in ("actor", "critic", "target_critic"):
        for name, value in eager[part].items():
            torch.testing.assert_close(compiled[part][name], value, rtol=1e-4, atol=1e-5)
