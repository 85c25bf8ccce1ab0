"""Behaviour cloning: fits a known deterministic behaviour policy, bounded outputs, seeded
weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from domain_pipe.data.batch import TransitionBatch
from domain_pipe.probes.bc import BCPolicy, fit_bc

OBS_DIM, ACT_DIM, SIZE = 4, 2, 512
HIDDEN = 32


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


WEIGHT = np.random.default_rng(100).normal(size=(OBS_DIM, ACT_DIM)).astype(np.float32)


def _behaviour_batch(seed: int = 0, size: int = SIZE, action_scale: float = 1.0) -> TransitionBatch:
    """Transitions whose actions are a = action_scale · tanh(s W), states N(0, I) from ``seed``."""
    obs = np.random.default_rng(seed).normal(size=(size, OBS_DIM)).astype(np.float32)
    weight = WEIGHT
    actions = (action_scale * np.tanh(obs @ weight)).astype(np.float32)
    timeouts = np.zeros(size, dtype=bool)
    timeouts[9::10] = True
    return TransitionBatch(
        obs,
        actions,
        np.zeros(size, np.float32),
        obs + 0.1,
        np.zeros(size, dtype=bool),
        timeouts,
        np.arange(0, size, 10),
    )


def _predict(policy: BCPolicy, obs: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return policy(torch.as_tensor(obs)).numpy()


def _fit(batch: TransitionBatch, seed: int = 0, steps: int = 300) -> BCPolicy:
    return fit_bc(batch, steps, _gen(seed), hidden=HIDDEN, batch_size=64, lr=3e-3)


def test_fit_beats_a_constant_predictor_by_far() -> None:
    batch = _behaviour_batch()
    policy = _fit(batch)
    held_out = _behaviour_batch(seed=1)  # same W, fresh states
    obs, act = held_out.observations, held_out.actions
    bc_mse = float(np.mean((_predict(policy, obs) - act) ** 2))
    constant_mse = float(np.mean((batch.actions.mean(axis=0) - act) ** 2))
    assert constant_mse > 0.1  # the targets really vary
    assert bc_mse < 0.1 * constant_mse


def test_untrained_policy_is_no_better_than_constant() -> None:
    """The MSE test above measures training: zero steps leaves the error at least a constant's."""
    batch = _behaviour_batch()
    policy = fit_bc(batch, 0, _gen(), hidden=HIDDEN)
    mse = float(np.mean((_predict(policy, batch.observations) - batch.actions) ** 2))
    constant_mse = float(np.mean((batch.actions.mean(axis=0) - batch.actions) ** 2))
    assert mse > 0.5 * constant_mse


def test_outputs_are_bounded_with_one_row_per_state() -> None:
    policy = _fit(_behaviour_batch(), steps=20)
    far = 100.0 * np.random.default_rng(3).normal(size=(37, OBS_DIM)).astype(np.float32)
    out = _predict(policy, far)
    assert out.shape == (37, ACT_DIM)
    assert np.all(out >= -1.0) and np.all(out <= 1.0)


def test_returns_policy_in_eval_mode() -> None:
    assert not _fit(_behaviour_batch(), steps=1).training


def test_actions_outside_the_box_are_clamped_to_it() -> None:
    """Targets of ±3 are regressed as ±1: the fit approaches the bound, and its loss is finite."""
    batch = _behaviour_batch(action_scale=3.0)
    batch.actions = np.sign(batch.actions) * 3.0
    policy = _fit(batch, steps=300)
    pred = _predict(policy, batch.observations)
    clamped = np.sign(batch.actions)
    assert float(np.mean((pred - clamped) ** 2)) < 0.1


def test_same_seed_gives_identical_weights() -> None:
    batch = _behaviour_batch()
    a, b = _fit(batch, seed=5, steps=30), _fit(batch, seed=5, steps=30)
    for (name, pa), (_, pb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(pa, pb), name


def test_different_seed_gives_different_weights() -> None:
    batch = _behaviour_batch()
    a, c = _fit(batch, seed=5, steps=30), _fit(batch, seed=6, steps=30)
    assert not torch.equal(a.net[0].weight, c.net[0].weight)


@pytest.mark.parametrize("steps", [0, 25])
def test_weights_do_not_depend_on_the_global_rng(steps: int) -> None:
    batch = _behaviour_batch()
    torch.manual_seed(1)
    a = _fit(batch, seed=2, steps=steps)
    torch.manual_seed(999)
    b = _fit(batch, seed=2, steps=steps)
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)


def test_initialisation_is_fan_in_uniform() -> None:
    policy = BCPolicy(OBS_DIM, ACT_DIM, HIDDEN, _gen())
    first = policy.net[0].weight.detach()
    bound = 1.0 / np.sqrt(OBS_DIM)
    assert first.shape == (HIDDEN, OBS_DIM)
    assert float(first.abs().max()) <= bound
    assert float(first.abs().max()) > 0.5 * bound  # spread over the range, not all zero
