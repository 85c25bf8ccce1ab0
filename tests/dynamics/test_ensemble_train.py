"""fit_ensemble / EnsembleTrainer: fits a known linear system, stops early, keeps best weights,
picks the lowest-MSE members as elites, and resumes bit-for-bit from a weights_only checkpoint."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from domain_pipe.core.errors import StageError, UserError
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.dynamics.ensemble_config import EnsembleConfig
from domain_pipe.dynamics.train import EnsembleTrainer, fit_ensemble, select_elites

NOISE_STD = 0.05
# A small, fast config for a linear problem (the paper's 4 × 200 / lr 1e-4 needs far more steps
# on 2 000 transitions; the mechanics under test do not depend on the sizes).
LINEAR = EnsembleConfig(
    hidden=(32, 32), weight_decay=(1e-5, 1e-5, 1e-5), lr=3e-3, batch_size=64, max_epochs=400
)


def linear_batch(n: int, seed: int, obs_dim: int = 3, act_dim: int = 2) -> TransitionBatch:
    """s' = A s + B a + ε, r = c·s + d·a + ε, ε ~ N(0, NOISE_STD²); i.i.d. one-step episodes."""
    rng = np.random.default_rng(seed)
    a_mat = np.eye(obs_dim) + 0.3 * rng.standard_normal((obs_dim, obs_dim))
    b_mat = rng.standard_normal((act_dim, obs_dim))
    c, d = rng.standard_normal(obs_dim), rng.standard_normal(act_dim)
    obs = rng.standard_normal((n, obs_dim))
    act = rng.uniform(-1, 1, (n, act_dim))
    next_obs = obs @ a_mat.T + act @ b_mat + NOISE_STD * rng.standard_normal((n, obs_dim))
    rewards = obs @ c + act @ d + NOISE_STD * rng.standard_normal(n)
    f32 = lambda x: x.astype(np.float32)  # noqa: E731
    return TransitionBatch(
        f32(obs),
        f32(act),
        f32(rewards),
        f32(next_obs),
        np.zeros(n, bool),
        np.ones(n, bool),
        np.arange(n),
        source="memory:linear",
    )


@pytest.fixture(scope="module")
def linear_fit():
    batch = linear_batch(2000, seed=0)
    trainer = EnsembleTrainer(batch, LINEAR, torch.Generator().manual_seed(0))
    while not trainer.done:
        trainer.step_epoch()
    return trainer, trainer.finish()


def test_fits_linear_system_and_stops_early(linear_fit):
    _, result = linear_fit
    assert result.stopped_early and result.epochs < LINEAR.max_epochs
    assert result.curves[-1]["epochs_since_update"] == LINEAR.patience
    assert all(not any(c["improved"]) for c in result.curves[-LINEAR.patience :])
    noise_var = NOISE_STD**2
    elite_mse = np.asarray(result.holdout_mse)[result.elites]
    assert elite_mse.max() < 2 * noise_var, elite_mse  # the noise floor is noise_var


def test_holdout_split_sizes_and_disjoint(linear_fit):
    trainer, _ = linear_fit
    assert len(trainer.holdout_index) == 400 and len(trainer.train_index) == 1600  # min(20%, 1000)
    assert len(set(trainer.holdout_index.tolist()) | set(trainer.train_index.tolist())) == 2000
    big = EnsembleTrainer(linear_batch(6000, seed=1), LINEAR, torch.Generator().manual_seed(0))
    assert len(big.holdout_index) == 1000
    with pytest.raises(UserError, match="too few"):
        EnsembleTrainer(linear_batch(3, seed=1), LINEAR, torch.Generator().manual_seed(0))


def test_bootstrap_rows_differ_per_member(linear_fit):
    trainer, _ = linear_fit
    rows = trainer.member_rows  # (E, N_train) indices drawn with replacement
    assert rows.shape == (7, 1600) and not torch.equal(rows[0], rows[1])
    assert len(rows[0].unique()) < 1600  # duplicates: a bootstrap, not a permutation
    plain = EnsembleTrainer(
        linear_batch(2000, seed=0),
        dataclasses.replace(LINEAR, bootstrap=False),
        torch.Generator().manual_seed(0),
    )
    assert all(len(r.unique()) == 1600 for r in plain.member_rows)


def test_elites_are_lowest_mse_and_best_weights_are_kept(linear_fit):
    _, result = linear_fit
    assert (
        result.elites == np.argsort(result.holdout_mse, kind="stable")[: LINEAR.num_elites].tolist()
    )
    for member in range(LINEAR.num_members):  # each member's weights come from its own best epoch
        best_epochs = [c for c in result.curves if c["improved"][member]]
        assert result.holdout_mse[member] == best_epochs[-1]["holdout_mse"][member]
        assert (
            result.holdout_mse[member]
            <= min(c["holdout_mse"][member] for c in result.curves) * 1.01 + 1e-12
        )


def test_corrupted_members_are_not_elites():
    batch = linear_batch(1000, seed=2)
    trainer = EnsembleTrainer(
        batch, dataclasses.replace(LINEAR, max_epochs=15), torch.Generator().manual_seed(1)
    )
    while not trainer.done:
        trainer.step_epoch()
    bad = [1, 4]
    gen = torch.Generator().manual_seed(3)
    for _name, value in trainer.best_state.items():
        if value.dim() == 3:  # per-member layer tensors (E, ·, ·)
            value[bad] += torch.randn(value[bad].shape, generator=gen)
    result = trainer.finish()
    assert not set(bad) & set(result.elites)
    assert min(result.holdout_mse[i] for i in bad) > max(
        result.holdout_mse[i] for i in result.elites
    )
    assert select_elites(torch.tensor(result.holdout_mse), 5) == result.elites


def _curves_without_time(curves: list[dict]) -> list[dict]:
    return [{k: v for k, v in c.items() if k != "wall_s"} for c in curves]


def _assert_tensors_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_resume_from_checkpoint_is_bit_identical(tmp_path):
    batch = linear_batch(600, seed=3)
    config = dataclasses.replace(LINEAR, max_epochs=6, patience=100)
    straight = fit_ensemble(batch, config, torch.Generator().manual_seed(5))

    saved = []
    first = EnsembleTrainer(batch, config, torch.Generator().manual_seed(5))
    for _ in range(3):
        first.step_epoch()
    torch.save(first.state_dict(), tmp_path / "trainer.pt")
    state = torch.load(tmp_path / "trainer.pt", weights_only=True)
    resumed = fit_ensemble(
        batch,
        config,
        torch.Generator().manual_seed(99),
        resume=state,
        checkpoint=lambda t: saved.append(t.epoch),
    )
    assert saved == [4, 5, 6]
    assert _curves_without_time(resumed.curves) == _curves_without_time(straight.curves)
    _assert_tensors_equal(resumed.model.state_dict(), straight.model.state_dict())
    assert resumed.elites == straight.elites


def test_resume_rejects_other_config():
    batch = linear_batch(300, seed=4)
    state = EnsembleTrainer(batch, LINEAR, torch.Generator().manual_seed(0)).state_dict()
    other = EnsembleTrainer(
        batch, dataclasses.replace(LINEAR, lr=1e-4), torch.Generator().manual_seed(0)
    )
    with pytest.raises(StageError, match="another config"):
        other.load_state_dict(state)
