"""GaussianEnsemble: batched forward == a loop over members, bounded log-variance, the loss
terms."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from torch.nn import functional as F

from domain_pipe.dynamics.ensemble import GaussianEnsemble, soft_bound_logvar
from domain_pipe.dynamics.ensemble_config import EnsembleConfig
from domain_pipe.store.stage import make_params, params_dict

SMALL = EnsembleConfig(
    num_members=4, num_elites=2, hidden=(16, 12), weight_decay=(1e-3, 2e-3, 3e-3)
)
OBS, ACT = 5, 2


def _model(config: EnsembleConfig = SMALL, seed: int = 0) -> GaussianEnsemble:
    model = GaussianEnsemble(OBS, ACT, config, torch.Generator().manual_seed(seed))
    data = torch.randn(64, OBS + ACT, generator=torch.Generator().manual_seed(seed + 1)) * 3 + 1
    model.fit_scaler(data)
    return model


def _member_by_hand(model: GaussianEnsemble, e: int, obs: torch.Tensor, act: torch.Tensor):
    """Member e computed with plain matmuls from the [E, in, out] weights.
    obs (B, o) -> (B, o+1) x2."""
    x = (torch.cat([obs, act], -1) - model.input_mean) / model.input_std
    layers = model.net.layers
    for i, layer in enumerate(layers):
        x = x @ layer.weight[e] + layer.bias[e, 0]
        if i < len(layers) - 1:
            x = F.silu(x)
    mean, raw = x[:, : OBS + 1], x[:, OBS + 1 :]
    logvar = model.max_logvar[0] - F.softplus(model.max_logvar[0] - raw)
    logvar = model.min_logvar[0] + F.softplus(logvar - model.min_logvar[0])
    return mean, logvar


def _inputs(lead: tuple[int, ...], seed: int = 2):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*lead, OBS, generator=g), torch.randn(*lead, ACT, generator=g)


def test_batched_forward_equals_loop_over_members():
    model = _model()
    obs, act = _inputs((33,))
    mean, logvar = model(obs, act)
    assert mean.shape == logvar.shape == (4, 33, OBS + 1)
    for e in range(4):
        m, lv = _member_by_hand(model, e, obs, act)
        torch.testing.assert_close(mean[e], m, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(logvar[e], lv, rtol=1e-5, atol=1e-5)


def test_per_member_batches_and_member_subsets():
    model = _model()
    obs, act = _inputs((4, 9))  # one batch per member
    mean, logvar = model(obs, act)
    for e in range(4):
        m, lv = _member_by_hand(model, e, obs[e], act[e])
        torch.testing.assert_close(mean[e], m, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(logvar[e], lv, rtol=1e-5, atol=1e-5)
    shared_obs, shared_act = _inputs((9,))
    full, _ = model(shared_obs, shared_act)
    subset, _ = model(shared_obs, shared_act, members=torch.tensor([3, 1]))
    torch.testing.assert_close(subset, full[[3, 1]])


def test_scaler_ignores_constant_inputs():
    model = GaussianEnsemble(OBS, ACT, SMALL, torch.Generator().manual_seed(0))
    data = torch.randn(50, OBS + ACT)
    data[:, 0] = 4.0
    model.fit_scaler(data)
    assert model.input_std[0] == 1.0 and model.input_mean[0] == 4.0
    assert torch.isfinite(model(*_inputs((3,)))[0]).all()


@pytest.mark.parametrize("raw", [-1e6, -50.0, -10.0, 0.5, 50.0, 1e6])
def test_nll_gradient_finite_at_and_beyond_bounds(raw: float):
    model = _model()
    out = model.out_dim
    with torch.no_grad():  # push the raw log-variance output of every member to `raw`
        last = model.net.layers[-1]
        last.weight[:, :, out:] = 0.0
        last.bias[:, :, out:] = raw
    obs, act = _inputs((4, 16))
    target = torch.randn(4, 16, out) * 100  # far from the predicted mean as well
    loss, nll = model.loss(obs, act, target)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(nll).all()
    for name, param in model.named_parameters():
        assert param.grad is not None and torch.isfinite(param.grad).all(), name
    _, logvar = model(obs, act)
    assert (logvar <= model.max_logvar + 1e-4).all() and (logvar >= model.min_logvar - 1e-4).all()


def test_soft_bounds_are_monotone_and_inside():
    raw = torch.linspace(-100, 100, 2001)
    out = soft_bound_logvar(raw, torch.tensor(0.5), torch.tensor(-10.0))
    # the outer softplus overshoots the upper bound by softplus(max − min) − (max − min) ≈ 3e-5
    assert (out.diff() >= 0).all() and out.min() >= -10.0 and out.max() <= 0.5 + 1e-4
    torch.testing.assert_close(
        out[1000], torch.tensor(0.0), atol=0.5, rtol=0
    )  # near identity inside


def test_loss_terms_match_their_definitions():
    model = _model()
    obs, act = _inputs((4, 10))
    target = torch.randn(4, 10, model.out_dim)
    loss, _ = model.loss(obs, act, target)
    mean, logvar = model(obs, act)
    nll = ((mean - target) ** 2 * torch.exp(-logvar) + logvar).mean(dim=(1, 2)).sum()
    bounds = 0.01 * (model.max_logvar.sum() - model.min_logvar.sum())
    decay = sum(
        d * 0.5 * (layer.weight**2).sum() for d, layer in zip(SMALL.weight_decay, model.net.layers)
    )
    torch.testing.assert_close(loss, nll + bounds + decay)


def test_config_round_trip_and_validation():
    config = EnsembleConfig()
    assert config.hidden == (200, 200, 200, 200) and config.weight_decay == (
        2.5e-5,
        5e-5,
        7.5e-5,
        7.5e-5,
        1e-4,
    )
    assert make_params(EnsembleConfig, params_dict(config), "config") == config
    assert all(not isinstance(v, tuple) for v in params_dict(config).values())
    with pytest.raises(ValueError, match="weight_decay"):
        dataclasses.replace(config, hidden=(200, 200))
    with pytest.raises(ValueError, match="num_elites"):
        dataclasses.replace(config, num_elites=8)
