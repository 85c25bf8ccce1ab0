"""bf16 updates (``core/precision.py``): matmuls in bfloat16, everything a run keeps in fp32, and
an update that lands near the fp32 one (the pinned reference of ``test_update_reference``)."""

from __future__ import annotations

import pytest
import torch
from test_update_reference import CASES, run_case, tensors

from domain_pipe.agents.networks import TanhGaussianActor, TwinCritic
from domain_pipe.core.precision import autocast
from domain_pipe.dynamics.ensemble import GaussianEnsemble
from domain_pipe.dynamics.ensemble_config import EnsembleConfig


def test_fp32_is_no_autocast_and_an_unknown_precision_is_refused() -> None:
    x = torch.randn(4, 8)
    with autocast("fp32", "cpu"):
        assert (x @ x.T).dtype == torch.float32
    with autocast("bf16", "cpu"):
        assert (x @ x.T).dtype == torch.bfloat16
    with pytest.raises(ValueError, match="precision must be one of"):
        autocast("fp16", "cpu")


def test_every_network_returns_fp32_under_bf16_autocast() -> None:
    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(5, 11), torch.rand(5, 3) * 2 - 1
    critic = TwinCritic(11, 3, (16, 16), 2, g)
    actor = TanhGaussianActor(11, 3, (16, 16), generator=g)
    config = EnsembleConfig(num_members=3, num_elites=2, hidden=(16,), weight_decay=(0.0, 0.0))
    ensemble = GaussianEnsemble(11, 3, config, g)
    with autocast("bf16", "cpu"):
        outputs = [critic(obs, act), *actor(obs, g), *ensemble(obs, act)]
    assert [o.dtype for o in outputs] == [torch.float32] * len(outputs)


def _move(start: dict, end: dict, network: str) -> torch.Tensor:
    """Every weight's change in one network (its state keys start with ``network.``)."""
    keys = sorted(k for k in start if k.startswith(f"{network}.") and start[k].is_floating_point())
    return torch.cat([(end[k] - start[k]).flatten() for k in keys])


@pytest.mark.parametrize("name", ["domain", "domain-state", "combo", "mopo"])
def test_a_bf16_update_keeps_fp32_state_and_lands_near_the_fp32_one(name: str) -> None:
    """Same init; two bf16 steps move every network in nearly the direction fp32 moves it (Adam's
    first steps are ±lr per weight, so directions, not element sizes, are what compare), yet
    not identically (the matmuls did run in bf16); losses within 5 %."""
    fp32, bf16 = run_case(CASES[name]), run_case(CASES[name], precision="bf16")
    start, end, want = tensors(bf16["before"]), tensors(bf16["after"]), tensors(fp32["after"])
    assert all(start[k].equal(v) for k, v in tensors(fp32["before"]).items())
    assert {t.dtype for t in end.values() if t.is_floating_point()} == {torch.float32}
    networks = ["actor", "critic"] + (["discriminator"] if "discriminator" in bf16["after"] else [])
    for network in networks:
        move_bf16, move_fp32 = _move(start, end, network), _move(start, want, network)
        assert not torch.equal(move_bf16, move_fp32), f"{network}: bf16 ran as fp32"
        cosine = torch.nn.functional.cosine_similarity(move_bf16, move_fp32, dim=0).item()
        assert cosine > 0.98, f"{network}: bf16 moves at cosine {cosine:.3f} to fp32's"
    for got, ref in zip(bf16["metrics"], fp32["metrics"]):
        for metric in ("critic_loss", "q_mean", "actor_loss"):
            assert got[metric] == pytest.approx(ref[metric], rel=0.05, abs=0.05), metric


def test_a_bf16_ensemble_fit_learns_with_fp32_weights() -> None:
    """fit-model's steps in bf16: the holdout error falls as in fp32, every weight stays fp32."""
    from domain_pipe.data.batch import TransitionBatch
    from domain_pipe.dynamics.train import EnsembleTrainer

    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(600, 3, generator=g), torch.rand(600, 2, generator=g) * 2 - 1
    next_obs = 0.9 * obs + 0.2 * torch.cat([act, act[:, :1]], dim=1)
    batch = TransitionBatch(
        observations=obs.numpy(),
        actions=act.numpy(),
        rewards=obs[:, 0].numpy(),
        next_observations=next_obs.numpy(),
        terminals=torch.zeros(600, dtype=torch.bool).numpy(),
        timeouts=torch.zeros(600, dtype=torch.bool).numpy(),
        episode_starts=torch.zeros(1, dtype=torch.long).numpy(),
    )
    config = EnsembleConfig(
        num_members=3, num_elites=2, hidden=(32, 32), weight_decay=(0.0,) * 3, lr=3e-3
    )
    mse = {}
    for precision in ("fp32", "bf16"):
        trainer = EnsembleTrainer(batch, config, torch.Generator().manual_seed(1), "cpu", precision)
        first = trainer.step_epoch()["holdout_mse"]
        for _ in range(8):
            last = trainer.step_epoch()["holdout_mse"]
        assert min(last) < 0.5 * min(first), precision
        assert {p.dtype for p in trainer.model.parameters()} == {torch.float32}
        mse[precision] = min(last)
    assert mse["bf16"] == pytest.approx(mse["fp32"], rel=0.3)


@pytest.mark.parametrize(
    "module,params",
    [
        ("train_policy", "TrainPolicyParams"),
        ("fit_model", "FitModelParams"),
        ("train_sac_online", "TrainSACOnlineParams"),
    ],
)
def test_every_training_stage_takes_fp32_or_bf16(module: str, params: str) -> None:
    import importlib

    from domain_pipe.data.checks import ParamError

    cls = getattr(importlib.import_module(f"domain_pipe.stages.{module}"), params)
    assert cls().precision == "fp32" and cls(precision="bf16").precision == "bf16"
    with pytest.raises(ParamError, match="precision"):
        cls(precision="fp16")
