"""The fitted ensemble on the toy MDP (docs/design.md §2.5, Fig. 6b): accurate where the
behaviour policy a ~ N(0, 0.35) put data, uncertain (large spread across members) where it did
not.

Two fits of the same 1 000-transition dataset (one seed, not tuned):
- ``TOY``: the paper's architecture and loss with lr 1e-3 and batch 64 (MBPO's learning rate).
  With 1 000 transitions an epoch is only 4 steps at batch 256, and the paper's lr 1e-4 with the
  5-epoch / 1 % early stop ends the fit on a plateau where the model ignores a (below);
- ``EnsembleConfig()`` (the paper's): the spread still grows away from the data, but its
  accuracy is at the level of a constant predictor — kept as a strict xfail to document it.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from domain_pipe.data.toy import ToyDataConfig, generate_toy_dataset
from domain_pipe.dynamics.ensemble_config import EnsembleConfig
from domain_pipe.dynamics.train import FitResult, fit_ensemble
from domain_pipe.envs.toy import toy_mean, toy_std

# two fits to early stopping (200 x 4 units): ~17 s and ~9 s on 2 cores
pytestmark = pytest.mark.slow

TOY = EnsembleConfig(lr=1e-3, batch_size=64)
A_GRID = torch.linspace(-1, 1, 41)[:, None]  # (41, 1) actions at s = 0


def _fit(config: EnsembleConfig) -> FitResult:
    batch = generate_toy_dataset(ToyDataConfig(), np.random.default_rng(0))
    return fit_ensemble(batch, config, torch.Generator().manual_seed(0))


@torch.no_grad()
def _in_distribution_error(result: FitResult) -> tuple[float, float]:
    """(MSE of the elite-mean s' against the noise-free clipped μ(a), mean noise variance) on
    fresh data."""
    test = generate_toy_dataset(ToyDataConfig(), np.random.default_rng(123))
    obs, act = torch.as_tensor(test.observations), torch.as_tensor(test.actions)
    mean, _ = result.model(obs, act)  # (E, N, 2): [s' − s, r]
    pred = obs[:, 0] + mean[result.elites, :, 0].mean(dim=0)  # (N,)
    true = torch.as_tensor(np.clip(toy_mean(test.actions[:, 0]), -1, 1), dtype=torch.float32)
    return float(((pred - true) ** 2).mean()), float(np.mean(toy_std(test.actions[:, 0]) ** 2))


@torch.no_grad()
def _spread(result: FitResult) -> tuple[float, float]:
    """Mean std across all members of the predicted s' at s = 0: (|a| < 0.2, |a| > 0.8)."""
    mean, _ = result.model(torch.zeros_like(A_GRID), A_GRID)  # (E, 41, 2)
    spread = mean[:, :, 0].std(dim=0)  # (41,)
    a = A_GRID[:, 0].abs()
    return float(spread[a < 0.2].mean()), float(spread[a > 0.8].mean())


@pytest.fixture(scope="module")
def toy_fit() -> FitResult:
    return _fit(TOY)


@pytest.fixture(scope="module")
def paper_fit() -> FitResult:
    return _fit(EnsembleConfig())


def test_toy_model_accurate_in_data(toy_fit):
    error, noise_var = _in_distribution_error(toy_fit)
    assert error < noise_var, (error, noise_var)  # model error below the aleatoric noise (~1.25e-3)


def test_toy_model_uncertain_outside_data(toy_fit):
    inner, outer = _spread(toy_fit)
    assert outer > 1.5 * inner, (inner, outer)


def test_paper_config_spread_grows_outside_data(paper_fit):
    inner, outer = _spread(paper_fit)
    assert outer > inner, (inner, outer)


@pytest.mark.xfail(
    strict=True,
    reason="paper lr 1e-4 + 5-epoch early stop underfits 1 000 transitions "
    "(stops after ~70-80 epochs = ~300 steps, predicting about E[s'] for every a)",
)
def test_paper_config_accurate_in_data(paper_fit):
    error, noise_var = _in_distribution_error(paper_fit)
    assert error < noise_var, (error, noise_var)
