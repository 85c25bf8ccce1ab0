"""Pure penalty functions: ω modes, the ω-weighted CQL penalty, MOPO's reward penalty."""

from __future__ import annotations

import math

import pytest
import torch

from domain_pipe.agents.penalties import (
    importance_sampled_lse,
    kl_weights,
    mopo_reward,
    mopo_uncertainty,
    omega_entropy,
    omega_from_g,
    ratio_weights,
    uniform_omega,
    weighted_cql_penalty,
)

C, B, K1, K2, A, B_OFF = 2, 5, 3, 4, 3, 6


def _q_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "q_rand": torch.randn(C, B, K1, generator=g, dtype=torch.float64),
        "q_pi": torch.randn(C, B, K2, generator=g, dtype=torch.float64),
        "log_prob_pi": torch.randn(B, K2, generator=g, dtype=torch.float64),
        "q_offline": torch.randn(C, B_OFF, generator=g, dtype=torch.float64),
    }


def test_kl_weights_average_then_clamp() -> None:
    log_ratio = torch.tensor([[1.0, -3.0, 30.0], [3.0, 1.0, 30.0]])  # (m=2, B=3)
    g = kl_weights(log_ratio)
    assert g[0] == 2.0 and g[2] == 10.0
    assert 0 < g[1] <= 1.5e-45  # mean −1 clamps to the float32 value of 1e-45, not 0


def test_ratio_weights_clamp_then_average() -> None:
    log_ratio = torch.tensor([[math.log(0.5), 2.0], [math.log(0.25), -200.0]])
    g = ratio_weights(log_ratio)
    assert torch.allclose(g[0], torch.tensor(0.375))
    assert torch.allclose(g[1], torch.tensor(0.5))  # exp(2) clamps to 1, exp(−200) to 1e-45


def test_omega_is_a_detached_distribution() -> None:
    g = torch.tensor([1.0, 3.0, 0.0, 4.0], requires_grad=True)
    omega = omega_from_g(g)
    assert not omega.requires_grad
    assert torch.allclose(omega, torch.tensor([0.125, 0.375, 0.0, 0.5]))
    floor = kl_weights(-torch.ones(10, 8))  # every g at the clamp floor → uniform
    assert torch.allclose(omega_from_g(floor), uniform_omega(8))
    assert torch.equal(omega_from_g(torch.zeros(4)), uniform_omega(4))  # flushed denormals: no NaN
    assert torch.allclose(omega_entropy(uniform_omega(8)), torch.tensor(math.log(8)))


def _brute_force_lse(q: list[float], log_mu: list[float]) -> float:
    """log of the mean of exp(Q − log μ), one Python float at a time."""
    return math.log(sum(math.exp(qk - lk) for qk, lk in zip(q, log_mu)) / len(q))


def test_importance_sampled_lse_matches_brute_force() -> None:
    data = _q_batch()
    lse = importance_sampled_lse(data["q_rand"], data["q_pi"], data["log_prob_pi"], A)  # (C, B)
    assert lse.shape == (C, B)
    for c in range(C):
        for i in range(B):
            q = data["q_rand"][c, i].tolist() + data["q_pi"][c, i].tolist()
            log_mu = [A * math.log(0.5)] * K1 + data["log_prob_pi"][i].tolist()
            assert lse[c, i].item() == pytest.approx(_brute_force_lse(q, log_mu), abs=1e-12)


def test_importance_sampled_lse_estimates_the_integral() -> None:
    # Q(a) = Σ_j a_j on [-1, 1]^2: log ∫ exp Q da = 2·log(2·sinh(1)); uniform proposals only.
    g = torch.Generator().manual_seed(3)
    actions = torch.rand(1, 200_000, 2, generator=g, dtype=torch.float64) * 2 - 1
    q_rand = actions.sum(dim=-1)[None]  # (1, 1, K1)
    empty = torch.zeros(1, 1, 0, dtype=torch.float64)
    estimate = importance_sampled_lse(q_rand, empty, torch.zeros(1, 0, dtype=torch.float64), 2)
    assert estimate.item() == pytest.approx(2 * math.log(2 * math.sinh(1.0)), abs=5e-3)


def test_uniform_omega_penalty_is_combo_written_out_by_hand() -> None:
    data = _q_batch(1)
    penalty = weighted_cql_penalty(
        data["q_rand"],
        data["q_pi"],
        data["log_prob_pi"],
        A,
        uniform_omega(B, dtype=torch.float64),
        data["q_offline"],
    )
    by_hand = (
        0.0  # COMBO / CQL(H): Σ_critics [mean_states log mean_k exp(Q − log μ) − mean_offline Q]
    )
    for c in range(C):
        per_state = []
        for i in range(B):
            terms = [
                math.exp(data["q_rand"][c, i, k].item() - A * math.log(0.5)) for k in range(K1)
            ]
            terms += [
                math.exp(data["q_pi"][c, i, k].item() - data["log_prob_pi"][i, k].item())
                for k in range(K2)
            ]
            per_state.append(math.log(sum(terms) / (K1 + K2)))
        by_hand += sum(per_state) / B - sum(data["q_offline"][c].tolist()) / B_OFF
    assert penalty.item() == pytest.approx(by_hand, abs=1e-12)


def test_weighted_penalty_weights_each_state_and_reaches_only_q() -> None:
    data = {k: v.clone().requires_grad_(True) for k, v in _q_batch(2).items()}
    omega = torch.tensor([0.5, 0.0, 0.25, 0.25, 0.0], dtype=torch.float64)
    penalty = weighted_cql_penalty(
        data["q_rand"], data["q_pi"], data["log_prob_pi"], A, omega, data["q_offline"]
    )
    lse = importance_sampled_lse(data["q_rand"], data["q_pi"], data["log_prob_pi"], A)
    expected = (
        sum(omega[i] * lse[c, i] for c in range(C) for i in range(B))
        - data["q_offline"].mean(dim=1).sum()
    )
    assert penalty.item() == pytest.approx(expected.item(), abs=1e-12)
    penalty.backward()
    assert data["log_prob_pi"].grad is None  # log π is a constant of the estimate
    assert torch.all(data["q_rand"].grad[:, 1] == 0)  # ω = 0 states get no push-down
    assert torch.allclose(
        data["q_offline"].grad, torch.full((C, B_OFF), -1.0 / B_OFF, dtype=torch.float64)
    )


def test_mopo_reward_known_value() -> None:
    sigma = torch.tensor([[[3.0, 4.0]], [[0.6, 0.8]]])  # (M=2, N=1, o+1=2): ‖σ‖ = 5 and 1
    logvar = 2 * sigma.log()
    assert torch.allclose(mopo_uncertainty(logvar), torch.tensor([5.0]))
    assert torch.allclose(mopo_reward(torch.tensor([1.0]), logvar, 0.5), torch.tensor([-1.5]))
