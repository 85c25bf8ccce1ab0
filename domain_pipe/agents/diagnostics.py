"""Diagnostics of DOMAIN's model-error estimate ℓ = log T̂/T (pure functions, no plotting).

- ``spearman``: rank correlation (average ranks for ties), numpy only.
- ``floor_share``: share of weights g at the lower clip of ``KL_CLIP`` (zero weight in ω).
- ``discriminator_accuracies``: noise-free accuracy of D_sa and D_sas on offline vs model rows.
- ``toy_pair_table`` / ``toy_discriminator_report``: on the paper's 1-D toy MDP, how well the
  Monte-Carlo mean of ℓ over model next states ranks the model's true error per (s, a) pair, and
  how many pairs the "kl" weight (and the k3 alternative, ``penalties.kl3_weights``) would clamp
  to the 1e-45 floor.

The toy's true mean next state is clip(μ(a), −1, 1) with μ of Table 4 (``data.toy.toy_mean``;
the sample s' is clipped to the state space, so μ(a) > 1 at |a| > 0.8 is not reachable), the same
reference as stage ``toy-q-analysis``. The model's mean next state is s + the elites' average
predicted mean Δs (``ModelEnv`` turns a Δs sample into s' = s + Δs).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np
import torch
from torch import Tensor

from domain_pipe.agents.discriminator import sampled_log_ratio
from domain_pipe.agents.penalties import KL_CLIP, kl3_weights, kl_weights
from domain_pipe.envs.toy import toy_mean

__all__ = [
    "discriminator_accuracies",
    "floor_share",
    "spearman",
    "toy_discriminator_report",
    "toy_pair_table",
    "toy_true_mean_next_state",
]


class _Discriminator(Protocol):
    def log_ratio(self, obs: Tensor, act: Tensor, next_obs: Tensor) -> Tensor: ...

    def logits(self, obs: Tensor, act: Tensor, next_obs: Tensor) -> tuple[Tensor, Tensor]: ...


class _Agent(Protocol):
    discriminator: _Discriminator


class _ModelEnv(Protocol):
    elites: Tensor | list[int]

    def sample_next_states(
        self, obs: Tensor, act: Tensor, num_samples: int, generator: torch.Generator
    ) -> Tensor: ...

    def model(self, obs: Tensor, act: Tensor) -> tuple[Tensor, Tensor]: ...


# ----------------------------------------------------------------------------- statistics
def _average_ranks(x: np.ndarray) -> np.ndarray:
    """1-based ranks of a 1-D array, tied values sharing the mean of their ranks. Returns (N,)."""
    _, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    starts = np.cumsum(counts) - counts  # (U,) 0-based first rank of each distinct value
    return (starts + (counts + 1) / 2.0)[inverse.reshape(-1)]


def spearman(x: Tensor | np.ndarray, y: Tensor | np.ndarray) -> float:
    """Spearman rank correlation: Pearson correlation of the average ranks (ties share ranks).

    Args: x, y: (N,) finite values (any shape, flattened; equal sizes).
    Returns: in [−1, 1]; ``nan`` when N < 2 or either input is constant (its ranks have no
    variance, so the correlation is undefined — scipy's convention).
    """
    x, y = (np.asarray(torch.as_tensor(v).detach().cpu(), np.float64).reshape(-1) for v in (x, y))
    if x.shape != y.shape:
        raise ValueError(f"x and y must have the same size, got {x.size} and {y.size}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("x and y must be finite")
    if x.size < 2:
        return float("nan")
    rx, ry = _average_ranks(x), _average_ranks(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    denominator = np.sqrt((rx * rx).sum() * (ry * ry).sum())
    if denominator == 0.0:
        return float("nan")
    return float(np.clip((rx * ry).sum() / denominator, -1.0, 1.0))


def floor_share(g: Tensor, floor: float = KL_CLIP[0]) -> float:
    """Share of entries of ``g`` at or below the lower clip ``floor`` (weight ≈ 0 in ω).

    ``floor`` is compared in ``g``'s dtype (1e-45 rounds to the float32 denormal 1.4e-45 that
    ``clamp`` produces). Args: g (*,). Returns: in [0, 1]; nan for an empty ``g``.
    """
    if g.numel() == 0:
        return float("nan")
    threshold = torch.tensor(floor, dtype=g.dtype, device=g.device)
    return float((g <= threshold).double().mean())


@torch.no_grad()
def discriminator_accuracies(
    discriminator: _Discriminator, offline: dict[str, Tensor], model: dict[str, Tensor]
) -> dict[str, float]:
    """Accuracy of D_sa and D_sas on offline (class 0) vs model (class 1) rows, without the
    training noise (the same argmax rule as the training metrics).

    Args: offline, model: batches with observations (B, o), actions (B, a), next_observations
    (B, o). Returns: {"accuracy_sa", "accuracy_sas"}.
    """
    correct_sa, correct_sas, total = 0.0, 0.0, 0
    for label, batch in ((0, offline), (1, model)):
        z_sa, z_sas = discriminator.logits(
            batch["observations"], batch["actions"], batch["next_observations"]
        )  # (B, 2) each
        correct_sa += float((z_sa.argmax(dim=-1) == label).sum())
        correct_sas += float((z_sas.argmax(dim=-1) == label).sum())
        total += z_sa.shape[0]
    return {"accuracy_sa": correct_sa / total, "accuracy_sas": correct_sas / total}


# ----------------------------------------------------------------------------- toy MDP
def toy_true_mean_next_state(actions: np.ndarray) -> np.ndarray:
    """clip(μ(a), −1, 1): the toy's true mean next state (Table 4 μ, inside the state space)."""
    return np.clip(toy_mean(actions), -1.0, 1.0)


def _model_mean_next_state(model_env: _ModelEnv, obs: Tensor, act: Tensor) -> Tensor:
    """s + mean over elites of the predicted mean Δs. Args: obs (N, o), act (N, a).
    Returns: (N, o)."""
    mean, _ = model_env.model(obs, act)  # (E, N, o + 1) every member
    elites = torch.as_tensor(model_env.elites, dtype=torch.long, device=mean.device)
    return obs + mean[elites, :, :-1].mean(dim=0)


@torch.no_grad()
def toy_pair_table(
    agent: _Agent,
    model_env: _ModelEnv,
    states: Tensor,
    actions: Tensor,
    generator: torch.Generator,
    num_samples: int,
    true_mean: Callable[[np.ndarray], np.ndarray] = toy_true_mean_next_state,
) -> dict[str, np.ndarray]:
    """Per pair (s_i, a_i): ℓ over m model next states, its weights, and the true model error.

    Args:
        agent: anything with ``discriminator.log_ratio`` (a loaded ``ModelBasedAgent``).
        model_env: ``ModelEnv`` (or a fake with ``sample_next_states``, ``model`` returning
            every member's (E, N, o+1) mean / log-variance, and ``elites``).
        states (N, o), actions (N, a): the pairs, on the model's device.
        generator: RNG of the m next states (``model_env.sample_next_states``).
        num_samples: m.
        true_mean: actions (N, a) → true mean next state (N, o) as numpy (toy default).

    Returns (numpy, one row per pair): ``log_ratio_mean`` (N,) ℓ̄ = mean_k ℓ(s, a, s'_k);
    ``log_ratio_min`` / ``log_ratio_max`` (N,) over the m samples; ``g_kl`` (N,) = clamp(ℓ̄,
    1e-45, 10) ("kl" mode) and ``g_k3`` (N,) from the same samples, both in ℓ's dtype;
    ``model_error`` (N,) = ‖model mean s' − true mean s'‖₂ (|·| in 1-D).
    """
    log_ratio = sampled_log_ratio(
        agent.discriminator, model_env, states, actions, num_samples, generator
    )  # (m, N)
    model_mean = _model_mean_next_state(model_env, states, actions).double().cpu()  # (N, o)
    reference = torch.as_tensor(
        np.asarray(true_mean(actions.double().cpu().numpy()), np.float64)
    ).reshape(model_mean.shape)  # (N, o)
    as_numpy = lambda t: t.double().cpu().numpy()  # noqa: E731
    return {
        "log_ratio_mean": as_numpy(log_ratio.mean(dim=0)),
        "log_ratio_min": as_numpy(log_ratio.amin(dim=0)),
        "log_ratio_max": as_numpy(log_ratio.amax(dim=0)),
        # g keeps ℓ's dtype, so the floor stays the exact value clamp produced (``floor_share``)
        "g_kl": kl_weights(log_ratio).cpu().numpy(),
        # k3: clamp(mean_k [exp(−ℓ_k) − 1 + ℓ_k], 1e-45, 10), terms ≥ 0 ("kl3" ω mode)
        "g_k3": kl3_weights(log_ratio).cpu().numpy(),
        "model_error": (model_mean - reference).norm(dim=-1).numpy(),
    }


def toy_discriminator_report(
    agent: _Agent,
    model_env: _ModelEnv,
    states: Tensor,
    actions: Tensor,
    generator: torch.Generator,
    num_samples: int,
    support_halfwidth: float = 0.35,
    held_out: dict[str, Tensor] | None = None,
) -> dict[str, float | int]:
    """How well ℓ̄ tracks the toy model's error, and how many pairs hit the weight floor.

    Args:
        agent, model_env, states (N, o), actions (N, a), generator, num_samples: as in
            ``toy_pair_table`` (e.g. offline states paired with actions on a grid over [−1, 1]).
        support_halfwidth: a pair is in the behaviour support when max_j |a_j| < this
            (the behaviour std 0.35 of the toy data).
        held_out: optional offline rows (observations, actions, next_observations) not used to
            train the discriminator; adds the noise-free accuracies of D_sa and D_sas on them
            (class 0) vs the same (s, a) with one model next state each (class 1). D_sa sees
            identical (s, a) in both classes, so ≈ 0.5 is expected; D_sas above it means it
            separates the dynamics.

    Returns (JSON-ready): ``pairs``, ``in_support_pairs``, ``out_of_support_pairs``;
    ``spearman``, ``spearman_in_support``, ``spearman_out_of_support`` of (ℓ̄, model error)
    (nan for < 2 pairs or a constant ℓ̄ / error); ``log_ratio_mean`` / ``_min`` / ``_max`` of ℓ̄
    over pairs and ``log_ratio_sample_min`` / ``_max`` over all samples; ``floor_share_kl`` /
    ``floor_share_k3``: share of pairs whose g is at the 1e-45 floor; ``model_error_mean`` /
    ``_max``; with ``held_out``: ``accuracy_sa``, ``accuracy_sas``.
    """
    table = toy_pair_table(agent, model_env, states, actions, generator, num_samples)
    ell, error = table["log_ratio_mean"], table["model_error"]
    inside = actions.abs().amax(dim=-1).cpu().numpy() < support_halfwidth  # (N,)
    report: dict[str, float | int] = {
        "pairs": int(ell.size),
        "in_support_pairs": int(inside.sum()),
        "out_of_support_pairs": int((~inside).sum()),
        "spearman": spearman(ell, error),
        "spearman_in_support": spearman(ell[inside], error[inside]),
        "spearman_out_of_support": spearman(ell[~inside], error[~inside]),
        "log_ratio_mean": float(ell.mean()),
        "log_ratio_min": float(ell.min()),
        "log_ratio_max": float(ell.max()),
        "log_ratio_sample_min": float(table["log_ratio_min"].min()),
        "log_ratio_sample_max": float(table["log_ratio_max"].max()),
        "floor_share_kl": floor_share(torch.as_tensor(table["g_kl"])),
        "floor_share_k3": floor_share(torch.as_tensor(table["g_k3"])),
        "model_error_mean": float(error.mean()),
        "model_error_max": float(error.max()),
    }
    if held_out is not None:
        obs, act = held_out["observations"], held_out["actions"]
        model_rows = {
            "observations": obs,
            "actions": act,
            "next_observations": model_env.sample_next_states(obs, act, 1, generator)[0],
        }
        report.update(discriminator_accuracies(agent.discriminator, held_out, model_rows))
    return report
